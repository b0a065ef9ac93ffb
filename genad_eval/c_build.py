"""Build and load the evaluator's small C libraries (``genad_eval/*.c``) with the system's C compiler, on first use.

``library(name)`` returns the ctypes library of ``genad_eval/<name>.c`` or None. It is built with
``cc -O2 -shared -fPIC`` (no fast-math, no contraction of multiplies and adds into FMAs: every operation is the
IEEE operation the source writes, as numpy's) into ``$XDG_CACHE_HOME/genad`` (else ``~/.cache/genad``; a private
folder in the temporary directory where that is not writable), named by a hash of the source, the compiler, the
flags and the platform, written under a temporary name and renamed, so that concurrent first uses are safe.
None where there is no compiler, the build fails, the platform is Windows, or ``GENAD_EVAL_COMPILED=0`` is set:
every caller then has a numpy or Python route with the same results, slower. Call it before forking workers,
so that they inherit the loaded library.
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

_FLAGS = ["-O2", "-std=c99", "-shared", "-fPIC", "-ffp-contract=off", "-fno-fast-math"]
_LOADED: dict[str, ctypes.CDLL | None] = {}


def _cache_dir() -> Path | None:
    """A folder of this user's, not writable by others, for the built libraries; None if there is none."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    for folder in (Path(base) / "genad", Path(tempfile.gettempdir()) / f"genad-{os.getuid()}"):
        try:
            folder.mkdir(mode=0o700, parents=True, exist_ok=True)
            st = folder.stat()
            if st.st_uid == os.getuid() and not st.st_mode & 0o022 and os.access(folder, os.W_OK):
                return folder
        except OSError:
            continue
    return None


def _compiler() -> list[str] | None:
    cc = (sysconfig.get_config_var("CC") or "cc").split()
    for candidate in (cc, ["cc"], ["gcc"]):
        if candidate and shutil.which(candidate[0]):
            return candidate
    return None


def build(name: str) -> ctypes.CDLL | None:
    """``genad_eval/<name>.c`` built (if not in the cache yet) and loaded; None where it cannot be."""
    source_path = Path(__file__).with_name(f"{name}.c")
    if os.environ.get("GENAD_EVAL_COMPILED", "1") == "0" or sys.platform == "win32" or not source_path.exists():
        return None
    cc, folder = _compiler(), _cache_dir()
    if cc is None or folder is None:
        return None
    source = source_path.read_bytes()
    key = hashlib.sha256(b"\0".join([source, " ".join(cc + _FLAGS).encode(), platform.platform().encode(),
                                     platform.machine().encode()])).hexdigest()[:20]
    target = folder / f"{name}-{key}.so"
    if not target.exists():
        try:
            fd, partial = tempfile.mkstemp(dir=folder, prefix=f".{name}-", suffix=".so")
            os.close(fd)
        except OSError:
            return None
        try:
            done = subprocess.run([*cc, *_FLAGS, "-o", partial, str(source_path)], capture_output=True, timeout=120)
            if done.returncode != 0:
                return None
            os.replace(partial, target)
        except (OSError, subprocess.SubprocessError):
            return None
        finally:
            if os.path.exists(partial):
                os.unlink(partial)
    try:
        return ctypes.CDLL(str(target))
    except OSError:
        return None


def library(name: str) -> ctypes.CDLL | None:
    """``build(name)``, once per process (forked workers inherit it)."""
    if name not in _LOADED:
        _LOADED[name] = build(name)
    return _LOADED[name]
