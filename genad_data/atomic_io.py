"""Atomic file writes: write under a temporary name in the same folder, then rename.

A reader never sees a half-written file: either the old content (or nothing) or the complete new one.
"""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path


def write_bytes(path: Path | str, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (creating parent folders)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json(path: Path | str, obj: object, compact: bool = True) -> None:
    """Write ``obj`` as JSON atomically (compact separators, or indented when ``compact`` is False)."""
    text = json.dumps(obj, separators=(",", ":")) if compact else json.dumps(obj, indent=1) + "\n"
    write_bytes(path, text.encode())
