"""genad_eval: a standalone evaluator for end-to-end driving predictions (planning, motion, map, detection)."""
