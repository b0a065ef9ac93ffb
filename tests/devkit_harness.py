"""Run code under the official nuScenes devkit (nuscenes-devkit 1.2.0) in its own virtual environment.

The devkit pins numpy<2, so it cannot share genad's environment. ``ensure_devkit`` creates
``.venv-devkit`` beside the repository once (cached across runs; a file lock makes parallel test
processes wait for one install), and ``run_devkit`` executes a snippet there: the snippet reads the
JSON-decoded ``ARGS`` and assigns a JSON-serialisable ``RESULT``.
"""
from __future__ import annotations

import fcntl
import json
import os
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEVKIT_VENV = Path(os.environ.get("GENAD_DEVKIT_VENV", REPO / ".venv-devkit"))
DEVKIT_REQUIREMENT = "nuscenes-devkit==1.2.0"


def _python() -> Path:
    return DEVKIT_VENV / "bin" / "python"


def _ready() -> bool:
    if not _python().exists():
        return False
    probe = subprocess.run([str(_python()), "-c", "import nuscenes, nuscenes.map_expansion.map_api, nuscenes.can_bus.can_bus_api"],
                           capture_output=True)
    return probe.returncode == 0


def ensure_devkit() -> Path:
    """The devkit venv's python, installing it on first use."""
    DEVKIT_VENV.parent.mkdir(parents=True, exist_ok=True)
    lock_path = DEVKIT_VENV.parent / ".venv-devkit.lock"
    with open(lock_path, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not _ready():
            subprocess.run([sys.executable, "-m", "venv", str(DEVKIT_VENV)], check=True)
            subprocess.run([str(_python()), "-m", "pip", "install", "--quiet", DEVKIT_REQUIREMENT], check=True)
        fcntl.flock(lock, fcntl.LOCK_UN)
    return _python()


def run_devkit(code: str, timeout_s: float = 600.0, **args) -> object:
    """Execute ``code`` in the devkit venv with ``ARGS = args`` and return its ``RESULT``."""
    python = ensure_devkit()
    with tempfile.TemporaryDirectory() as tmp:
        args_path, result_path, script_path = (Path(tmp) / n for n in ("args.json", "result.json", "script.py"))
        args_path.write_text(json.dumps(args))
        script = (
            "import json, sys\n"
            f"ARGS = json.load(open({str(args_path)!r}))\n"
            "RESULT = None\n"
            + textwrap.dedent(code)
            + f"\njson.dump(RESULT, open({str(result_path)!r}, 'w'))\n"
        )
        script_path.write_text(script)
        proc = subprocess.run([str(python), str(script_path)], capture_output=True, text=True, timeout=timeout_s)
        if proc.returncode != 0:
            raise RuntimeError(f"devkit snippet failed (exit {proc.returncode}):\n{proc.stdout[-4000:]}\n{proc.stderr[-8000:]}")
        return json.loads(result_path.read_text())
