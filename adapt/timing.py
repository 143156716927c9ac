"""Where an adaptation run's wall time goes, by phase: saved as timings.json beside the run and
shown in report.html (bench/adapt_timing.py plots it)."""

from __future__ import annotations

import json
import time
from collections import defaultdict
from contextlib import contextmanager
from pathlib import Path


class PhaseTimer:
    """Seconds and counts per phase; nested phases are charged to the innermost one only."""

    def __init__(self):
        self.seconds: dict[str, float] = defaultdict(float)
        self.counts: dict[str, int] = defaultdict(int)
        self.t0 = time.perf_counter()
        self._stack: list[list] = []

    @contextmanager
    def phase(self, name: str):
        now = time.perf_counter()
        if self._stack:  # pause the enclosing phase
            outer = self._stack[-1]
            self.seconds[outer[0]] += now - outer[1]
        self._stack.append([name, now])
        try:
            yield
        finally:
            end = time.perf_counter()
            _, start = self._stack.pop()
            self.seconds[name] += end - start
            self.counts[name] += 1
            if self._stack:
                self._stack[-1][1] = end

    def add(self, name: str, seconds: float) -> None:
        self.seconds[name] += seconds
        self.counts[name] += 1

    def to_json(self) -> dict:
        total = time.perf_counter() - self.t0
        phases = {k: round(v, 2) for k, v in sorted(self.seconds.items(), key=lambda kv: -kv[1])}
        return {"wall_s": round(total, 2), "phases_s": phases, "counts": dict(self.counts),
                "other_s": round(total - sum(self.seconds.values()), 2)}

    def save(self, path: Path) -> None:
        from adapt.graph import atomic_write
        atomic_write(Path(path), json.dumps(self.to_json(), indent=1))
