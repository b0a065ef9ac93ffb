"""Shared fixtures: the devkit runner."""
from __future__ import annotations

import pytest

from tests.devkit_harness import run_devkit


@pytest.fixture(scope="session")
def devkit():
    """``devkit(code, **args) -> RESULT``: run a snippet under nuscenes-devkit 1.2.0 (see tests/devkit_harness.py)."""
    return run_devkit
