"""Progress bars on stderr for every long phase (tqdm), silenced with show=False."""

from __future__ import annotations

import sys
from contextlib import contextmanager


class _Bar:
    def __init__(self, bar):
        self._bar = bar

    def update(self, n: int = 1, **postfix) -> None:
        self._bar.update(n)
        if postfix:
            self._bar.set_postfix(**postfix)


@contextmanager
def bar(total: int, desc: str, unit: str = "it", show: bool = True):
    from tqdm import tqdm
    b = tqdm(total=total, desc=desc, unit=unit, mininterval=2.0, disable=not show, file=sys.stderr)
    try:
        yield _Bar(b)
    finally:
        b.close()
