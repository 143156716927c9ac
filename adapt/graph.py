"""The revision graph: every candidate with its code version, hypothesis, rollouts, assessment and
effects, linked to its parent. Persisted atomically (write + rename) after every step.

Priority (for extension and for the final choice): the estimated SR gain over the initial harness
(each race's paired difference on identical draws, summed down the lineage, adapt.race), then the
targeted and overall effects, then the earlier index. The final choice is made among the candidates
accepted: the initial harness, and every child whose race against its parent came out better (the
paired interval above 0 at the race's level) and whose assessment attributed the effect to the
family its hypothesis names (adapt.assess), whose parent was accepted too, or who raced better
than its nearest accepted ancestor as well (adapt.race.against_ancestor). A child that won
rollouts without a statistically better race, or whose change moved another family than it
claims, is not chosen.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

VERSION = "revision-graph/1"


def atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


class RevisionGraph:
    def __init__(self, path: Path, data: dict):
        self.path, self.data = path, data

    @classmethod
    def create(cls, path: Path, config: dict) -> "RevisionGraph":
        g = cls(path, {"version": VERSION, "config": config, "nodes": [], "hypotheses": {},
                       "done": False, "selected": None, "round": 0})
        g.save()
        return g

    @classmethod
    def load(cls, path: Path) -> "RevisionGraph":
        data = json.loads(Path(path).read_text())
        if data.get("version") != VERSION:
            raise ValueError(f"{path} is not a {VERSION} file")
        return cls(Path(path), data)

    def save(self) -> None:
        atomic_write(self.path, json.dumps(self.data, indent=1))

    @property
    def nodes(self) -> list[dict]:
        return self.data["nodes"]

    def add(self, **node) -> dict:
        node = {"index": len(self.nodes), "status": "proposed", "active": False, "adapt": None,
                "assessment": None, **node}
        self.nodes.append(node)
        return node

    def lineage(self, node: dict) -> list[dict]:
        out = []
        while node is not None:
            out.append(node)
            node = self.nodes[node["parent"]] if node.get("parent") is not None else None
        return out

    def tried(self, node: dict) -> set[str]:
        """Revisions already in this node's lineage, attempted as its children, or found to give an
        existing candidate's harness again (adapt.loop)."""
        names = {n["revision"] for n in self.lineage(node) if n.get("revision")}
        names |= {n["revision"] for n in self.nodes if n.get("parent") == node["index"] and n.get("revision")}
        return names | set(node.get("duplicates", ()))

    def evaluated(self) -> list[dict]:
        return [n for n in self.nodes if n["status"] == "evaluated"]

    @staticmethod
    def priority(node: dict) -> tuple:
        """The estimated gain over the initial harness (each race's paired difference, summed down
        the lineage: candidates raced on different prefixes compare), then the assessment's effects."""
        a = node.get("assessment") or {}
        return (node["adapt"].get("gain", 0.0) if node.get("adapt") else -1.0,
                a.get("targeted_effect", 0), a.get("overall_effect", 0), -node["index"])

    def accepted(self) -> list[dict]:
        """The initial harness and every evaluated child accepted, as its parent (or the ancestor
        it also raced better than) was (see above)."""
        ok = set()
        for n in self.nodes:  # parents come before their children
            a = n.get("assessment") or {}
            above = {n.get("parent"), ((n.get("race") or [{}])[-1].get("ancestor") or {}).get("index")}
            if n["status"] == "evaluated" and (n.get("parent") is None or (
                    above & ok and a.get("verdict") == "supported" and a.get("race") == "better")):
                ok.add(n["index"])
        return [self.nodes[i] for i in sorted(ok)]

    def active(self) -> list[dict]:
        return [n for n in self.nodes if n["active"]]

    def best(self, by: str = "priority") -> dict:
        if by == "sr":  # the ablation: adaptation SR alone, over every evaluated candidate
            return max(self.evaluated(), key=lambda n: (n["adapt"].get("gain", 0.0), -n["index"]))
        return max(self.accepted(), key=self.priority)

    def support(self, name: str, verdict: str) -> None:
        h = self.data["hypotheses"].setdefault(name, {"supported": 0, "falsified": 0, "untested": 0})
        h[verdict] += 1
