"""Thin click front-ends over the genad libraries."""
