"""Progress bars for long jobs (tqdm on stderr), or a silent stand-in."""
from __future__ import annotations


class _NoBar:
    def update(self, n: int) -> None: ...
    def close(self) -> None: ...


def progress_bar(total: int, enabled: bool, unit: str, desc: str):
    """A tqdm bar over ``total`` items of ``unit``, or an object with the same ``update``/``close`` that prints nothing."""
    if not enabled:
        return _NoBar()
    from tqdm import tqdm
    return tqdm(total=total, unit=unit, desc=desc)
