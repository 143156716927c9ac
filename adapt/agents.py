"""The adaptation agents. ``offline``: deterministic, rule-based, no network. Each role gets only
its own inputs (separate contexts); the ablation flags merge or share them as the paper's ablations
do.

- analysis: evidence -> events, signature, hypotheses (adapt.analysis)
- revision: source + hypotheses + graph history -> exact edits with the hypothesis and predicted
  effect recorded before any rollout, or abstain
- assessment: measured comparison (adapt.assess) -> verdict; the attribution gate decides whether
  hypothesis support may change
"""

from __future__ import annotations

from adapt.analysis import analyse
from adapt.assess import verdict
from adapt.catalogue import BY_NAME, CATALOGUE


class OfflineAgents:
    name = "offline"

    def __init__(self, acfg, reasoner):
        self.acfg, self.reasoner = acfg, reasoner

    def analyse(self, evidence_dir, tried, memory):
        a = analyse(evidence_dir, tried, memory)
        if self.acfg.merge_evidence_hypotheses:
            # observations and explanations in one list: hypotheses lose their request-id evidence
            # and come in the order signatures were first seen, not by how much they explain
            for h in a["hypotheses"]:
                h["evidence"] = []
            first = []
            for r in a["rollouts"]:
                if r["signature"] and r["signature"] not in first:
                    first.append(r["signature"])
            a["hypotheses"].sort(key=lambda h: first.index(h["signature"]) if h["signature"] in first else 99)
        return a

    def revise(self, source: str, analysis: dict, parent: dict):
        if self.acfg.single_agent:  # one agent, no separate analysis: the catalogue in its fixed order
            tried = {h["revision"] for h in analysis["hypotheses"]}
            pool = [{"revision": r.name, "signature": r.signature, "hypothesis": r.hypothesis,
                     "expected_effect": r.expected_effect} for r in CATALOGUE if r.name in tried]
        else:
            pool = analysis["hypotheses"]
        for h in pool:
            rev = BY_NAME[h["revision"]]
            if all(source.count(old) == 1 for old, _ in rev.edits):
                return {"revision": rev.name, "edits": [list(e) for e in rev.edits],
                        "hypothesis": {**h, "tag": rev.tag, "mechanism": rev.mechanism},
                        "predicted_effect": rev.expected_effect}
        return None

    def judge(self, cmp: dict, node: dict) -> str:
        if self.acfg.shared_context or self.acfg.single_agent:
            # the assessor shares the reviser's context and reads its prediction: no gate
            return "supported" if cmp["overall_effect"] >= 0 else "falsified"
        return verdict(cmp)
