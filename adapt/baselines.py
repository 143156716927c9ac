"""Baselines for the adaptation claim, under the loop's budget, width and seeds, over the same
generated revision space (adapt.edit_space) as the full method.

- ``random``: each round proposes W edits drawn uniformly from the untested ones, each applied
  to the initial harness or to a candidate drawn uniformly from the evaluated ones.
- ``hill``: SR-only hill climbing: the W proposals of a round are random untested edits of the
  current best candidate by adaptation SR; a child becomes the current one only when its SR is
  higher. No hypotheses, no attribution gate.

Both choose their own parents (``parents(graph, acfg)``, which the loop asks for when an agent
has it) and their final candidate (``select``): the best adaptation score among every evaluated
candidate, whatever its assessment said, since neither has hypotheses to support or refute. Their
random draws are pure functions of the seed and the graph's state, so a resumed run draws what the
uninterrupted one drew.
"""

from __future__ import annotations

import zlib

import numpy as np

from adapt.analysis import observe
from adapt.edit_space import space
from adapt.search_agents import offers_of, proposal


def _rng(*key) -> np.random.Generator:
    return np.random.default_rng([int(k) & 0xFFFFFFFF for k in key])


class _SpaceSearch:
    name = ""
    why = ""

    def __init__(self, acfg, reasoner, seed: int = 0):
        self.acfg, self.reasoner, self.seed = acfg, reasoner, seed
        self.last_abstain = ""

    def analyse(self, evidence_dir, tried, memory):
        obs = observe(evidence_dir)  # only for the record: nothing below reads the signatures
        return {"signature": obs["signature"], "signature_counts": obs["signature_counts"], "hypotheses": [],
                "tried": sorted(tried), "offers": offers_of(evidence_dir)}

    def revise(self, source: str, analysis: dict, parent: dict):
        tried = set(analysis["tried"])
        pool = [e for e in space(source, offers=analysis.get("offers")) if e.name not in tried]  # the ranked agent's space
        if not pool:
            self.last_abstain = "every edit of this candidate's space was tried"
            return None
        self.last_abstain = ""
        e = pool[int(_rng(self.seed, parent["index"], len(tried), zlib.crc32(source.encode())).integers(len(pool)))]
        return proposal(e, {"hypothesis": self.why, "indicator": "", "falsifier": ""}, analysis["signature"])

    def select(self, graph, acfg) -> dict:
        return max(graph.evaluated(), key=graph.priority)

    def judge(self, cmp: dict, node: dict) -> str:
        """SR alone, no gate: higher is supported, lower falsified."""
        d = cmp["child_successes"] - cmp["parent_successes"]
        return "supported" if d > 0 else "falsified" if d < 0 else "untested"


class RandomSearch(_SpaceSearch):
    name = "random"
    why = "none: random search over the edit space"

    def parents(self, graph, acfg) -> list[dict]:
        pool = [n for n in graph.evaluated() if not n.get("exhausted")]
        if not pool:
            return []
        rng = _rng(self.seed, len(graph.nodes), graph.data["round"])
        return [pool[int(k)] for k in rng.integers(len(pool), size=acfg.width)]


class HillClimbing(_SpaceSearch):
    name = "hill"
    why = "none: SR-only hill climbing"

    def parents(self, graph, acfg) -> list[dict]:
        pool = graph.evaluated()
        # the earliest of the highest SR: a child replaces its parent only when strictly better
        best = max(pool, key=lambda n: (n["adapt"]["success_rate"], -n["index"]), default=None)
        return [] if best is None or best.get("exhausted") else [best] * acfg.width
