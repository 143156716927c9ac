"""The offline agents over the generated revision space (adapt.edit_space), and the choice of
offline agents for ``--agents``.

``offline`` (the default): the analysis turns evidence into mechanism hypotheses (adapt.ranking),
the revision agent ranks the parent's edit space by them and proposes the best untested edit, and
the assessment applies the attribution gate. The ablation flags act as in adapt.agents: with
``--single-agent`` there is no separate analysis and edits come in the space's own order; with
``--merge-evidence-hypotheses`` hypotheses lose their evidence and weights; with
``--shared-context`` or ``--single-agent`` the assessor reads the prediction and there is no gate.

``offline-catalogue``: the hand-written catalogue (adapt.agents). ``random``, ``hill``: the
baselines of adapt.baselines, over the same space.
"""

from __future__ import annotations

from adapt.analysis import observe
from adapt.assess import verdict
from pathlib import Path

from adapt.edit_space import parameters, space
from adapt.ranking import best_hypothesis, hypotheses, lessons, rank

OFFLINE_AGENTS = ("offline", "offline-catalogue", "random", "hill")


def offline_agents(name: str, acfg, reasoner, seed: int = 0):
    if name == "offline":
        return RankedAgents(acfg, reasoner)
    if name == "offline-catalogue":
        from adapt.agents import OfflineAgents
        return OfflineAgents(acfg, reasoner)
    from adapt.baselines import HillClimbing, RandomSearch
    if name == "random":
        return RandomSearch(acfg, reasoner, seed)
    if name == "hill":
        return HillClimbing(acfg, reasoner, seed)
    raise ValueError(f"unknown offline agents {name!r}; known: {', '.join(OFFLINE_AGENTS)}")


def proposal(edit, hypothesis: dict, signature: str) -> dict:
    """What the loop records for a child, before any rollout."""
    h = {**edit.as_hypothesis(), "signature": signature, **{k: v for k, v in hypothesis.items() if k != "tag"},
         "tag": edit.tag, "mechanism": edit.mechanism, "edit_hypothesis": edit.hypothesis}
    return {"revision": edit.name, "edits": [list(e) for e in edit.edits], "hypothesis": h,
            "predicted_effect": edit.predicted_effect}


class RankedAgents:
    name = "offline"

    def __init__(self, acfg, reasoner):
        self.acfg, self.reasoner = acfg, reasoner
        self.last_abstain = ""
        self._memory = None

    def analyse(self, evidence_dir, tried, memory):
        obs = observe(evidence_dir)
        self._memory = memory
        hyps = [] if self.acfg.single_agent else hypotheses(obs, memory, merged=self.acfg.merge_evidence_hypotheses)
        # this restart's assessed children (their evidence lies beside this candidate's)
        run = Path(evidence_dir).resolve().parents[1]
        mine = [r for r in (memory.records if memory is not None else [])
                if r.get("evidence") and Path(r["evidence"]).resolve().is_relative_to(run)]
        return {**obs, "hypotheses": hyps, "tried": sorted(tried), "assessed": mine}

    def revise(self, source: str, analysis: dict, parent: dict):
        if not analysis["signature_counts"]:
            self.last_abstain = "no failed rollouts to explain"
            return None
        tried = set(analysis["tried"])
        edits = space(source)
        if self.acfg.single_agent:  # one agent, no separate analysis: the space in its own order
            pool = [(0.0, e) for e in edits if e.name not in tried]
        else:
            learned = lessons(analysis["assessed"], parameters(source))
            pool = rank(edits, analysis["hypotheses"], tried, self._memory, learned)
        if not pool:
            self.last_abstain = "every edit of this candidate's space was tried"
            return None
        self.last_abstain = ""
        s, e = pool[0]
        h = best_hypothesis(e, analysis["hypotheses"]) or {
            "hypothesis": f"no failure signature implicates the {e.mechanism} mechanism; an untried edit"}
        return proposal(e, {**h, "score": s}, analysis["signature"])

    def judge(self, cmp: dict, node: dict) -> str:
        if self.acfg.shared_context or self.acfg.single_agent:
            return "supported" if cmp["overall_effect"] >= 0 else "falsified"
        return verdict(cmp)
