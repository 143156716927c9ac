"""Progress bars on stderr for every long phase (tqdm), silenced with show=False. A bar counts what
ends (rollouts done out of the batch), never a cap that the work may stop short of."""

from __future__ import annotations

import sys
from contextlib import contextmanager


class _Bar:
    def __init__(self, bar):
        self._bar = bar

    def update(self, n: int = 1, **postfix) -> None:
        self._bar.update(n)
        if postfix:
            self._bar.set_postfix(refresh=False, **postfix)

    def to(self, done: int, **postfix) -> None:
        """Move the count to ``done`` (what has ended so far; never backwards)."""
        self.update(max(0, done - self._bar.n), **postfix)


_enabled = True  # a CLI's --no-progress turns every bar of the process off (adapt's are deep in its loop)


def disable() -> None:
    global _enabled
    _enabled = False


@contextmanager
def bar(total: int, desc: str, unit: str = "it", show: bool = True):
    from tqdm import tqdm
    b = tqdm(total=total, desc=desc, unit=unit, mininterval=2.0, disable=not (show and _enabled), file=sys.stderr)
    try:
        yield _Bar(b)
    finally:
        b.close()
