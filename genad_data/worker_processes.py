"""Worker processes that end with their parent: a killed parent must not leave workers writing on."""
from __future__ import annotations

import ctypes
import os
import signal
import sys

_PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid: int) -> None:
    """In a forked worker: be killed (SIGKILL) when the parent dies (Linux ``prctl(PR_SET_PDEATHSIG)``; elsewhere
    nothing is set), leave SIGINT to the parent and let SIGTERM end the worker at once. Exits at once when the
    parent ``parent_pid`` is already gone."""
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:        # the parent died before prctl took effect
        os._exit(1)
