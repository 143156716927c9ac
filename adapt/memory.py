"""Adaptation memory: condensed lessons carried across tasks and suites (``--memory DIR``).

One JSON line per tested hypothesis: the issue (failure signature), the hypothesis and change,
its measured effect and verdict, the conditions (suite, executor, body) and a link to the evidence.
Retrieval ranks revisions by how often they were supported for a signature; runtime state and the
local search depth are not stored (they reset per task).
"""

from __future__ import annotations

import json
from pathlib import Path


class AdaptationMemory:
    def __init__(self, directory: Path | str | None):
        self.path = Path(directory) / "memory.jsonl" if directory else None
        self.records: list[dict] = []
        if self.path and self.path.exists():
            for line in self.path.read_text().splitlines():
                if line.strip():
                    self.records.append(json.loads(line))

    def add(self, record: dict) -> None:
        """Append a lesson; one with the id of a recorded one (a step redone after --resume) is not
        recorded twice."""
        if record.get("id") and any(r.get("id") == record["id"] for r in self.records):
            return
        self.records.append(record)
        if self.path:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with open(self.path, "a") as f:
                f.write(json.dumps(record) + "\n")

    def support(self, revision: str, signature: str) -> int:
        """Supported minus falsified outcomes of this revision for this signature, across tasks."""
        s = 0
        for r in self.records:
            if r.get("revision") == revision and r.get("signature") == signature:
                s += {"supported": 1, "falsified": -1}.get(r.get("verdict"), 0)
        return s

    def lessons(self, signature: str, limit: int = 5) -> list[dict]:
        hits = [r for r in self.records if r.get("signature") == signature]
        return hits[-limit:]
