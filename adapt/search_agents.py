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

from pathlib import Path

from adapt.analysis import family_hypotheses, observe
from adapt.assess import verdict
from adapt.edit_space import parameters, space
from adapt.ranking import _measured, best_hypothesis, hypotheses, lessons, rank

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


def offers_of(evidence_dir) -> tuple | None:
    """What the evaluated world gives a harness (its spec's ``offers``: proprioception / feedback
    keys, cameras), which units may rely on; None where the spec does not say (every unit offered,
    as the random and hill baselines' space is)."""
    import json
    results = Path(evidence_dir).parent / "results.json"
    try:
        from adahvla_jax.worlds import get_world
        offers = getattr(get_world(json.loads(results.read_text())["world"]), "offers", None)
    except (OSError, KeyError, ValueError):
        return None
    return tuple(offers) if offers is not None else None


def _units_named(name: str) -> set:
    """The units a structural edit's name mentions ("+a", "-a", "a->b", "a.k=v")."""
    from harness.mechanisms import UNITS
    return {u for u in UNITS if u in name}


def rank_structural(edits: list, families: list[dict], tried=frozenset(), assessed=()) -> list:
    """Structural edits (no parameter changes), best first, as (score, edit): the weight of the
    family hypotheses on the unit's family (the failed rollouts they would explain, as the value
    ranking counts them), plus the weight of the failure patterns the unit it puts in (inserted,
    swapped in or tuned) says it is written for (its ``ADDRESSES``: which of a family's behaviours
    fits what the evidence shows), plus what this restart measured for edits naming the same unit
    (one unit failing refutes no other of its family). A unit whose insertion this restart
    falsified has had its claim on those failures tested: inserting it again (on another parent)
    keeps only what was measured. Ties keep the space's order."""
    from harness.mechanisms import UNITS
    learned, refuted = {}, set()
    for r in assessed:
        for u in _units_named(r.get("revision") or ""):
            learned[u] = learned.get(u, 0.0) + _measured(r)
            if r.get("verdict") == "falsified" and (r.get("revision") or "").startswith("+"):
                refuted.add(u)
    pattern = {h["signature"]: h["weight"] for h in families if not h.get("secondary")}
    out = []
    for k, e in enumerate(edits):
        if e.name in tried:
            continue
        s = sum(h["weight"] for h in families if h["mechanism"] == e.mechanism)
        if e.tag in UNITS:
            s += sum(pattern.get(sig, 0.0) for sig in UNITS[e.tag].ADDRESSES)
        if (e.name.startswith("+") or "->" in e.name) and e.tag in refuted:
            s = 0.0
        sign = 1.0
        if e.name.startswith("-"):  # taking a unit out: its own measured gain counts against it
            s, sign = -0.5 * s, -1.0
        if "->" in e.name:  # a swap: the unit it puts in gains, the one it takes out loses what it measured
            out_, in_ = e.name.split("->", 1)
            s += learned.get(in_, 0.0) - learned.get(out_, 0.0)
        else:
            s += sign * sum(learned.get(u, 0.0) for u in _units_named(e.name))
        out.append((s, e.step, k, e))
    out.sort(key=lambda t: (-t[0], t[1], t[2]))
    return [(s, e) for s, _, _, e in out]


class RankedAgents:
    name = "offline"

    def __init__(self, acfg, reasoner):
        self.acfg, self.reasoner = acfg, reasoner
        self.last_abstain = ""
        self._memory = None

    def analyse(self, evidence_dir, tried, memory):
        obs = observe(evidence_dir)
        self._memory = memory
        merged = self.acfg.merge_evidence_hypotheses
        hyps = [] if self.acfg.single_agent else hypotheses(obs, memory, merged=merged)
        families = [] if self.acfg.single_agent else family_hypotheses(obs, merged=merged)
        # this restart's assessed children (their evidence lies beside this candidate's)
        run = Path(evidence_dir).resolve().parents[1]
        mine = [r for r in (memory.records if memory is not None else [])
                if r.get("evidence") and Path(r["evidence"]).resolve().is_relative_to(run)]
        return {**obs, "hypotheses": hyps, "family_hypotheses": families, "tried": sorted(tried), "assessed": mine,
                "offers": offers_of(evidence_dir)}

    def revise(self, source: str, analysis: dict, parent: dict):
        if not analysis["signature_counts"]:
            self.last_abstain = "no failed rollouts to explain"
            return None
        tried = set(analysis["tried"])
        edits = space(source, offers=analysis.get("offers"))
        if self.acfg.single_agent:  # one agent, no separate analysis: the space in its own order
            pool = [(0.0, e) for e in edits if e.name not in tried]
        else:
            learned = lessons(analysis["assessed"], parameters(source))
            values = [e for e in edits if e.changes]
            pool = rank(values, analysis["hypotheses"], tried, self._memory, learned)
            units = rank_structural([e for e in edits if not e.changes], analysis.get("family_hypotheses", []),
                                    tried, analysis["assessed"])
            pool = sorted(pool + units, key=lambda t: -t[0])  # stable: value edits first on a tie
        if not pool:
            self.last_abstain = "every edit of this candidate's space was tried"
            return None
        self.last_abstain = ""
        s, e = pool[0]
        h = best_hypothesis(e, analysis["hypotheses"] if e.changes else analysis.get("family_hypotheses", [])) or {
            "hypothesis": f"no failure signature implicates the {e.mechanism} mechanism; an untried edit"}
        return proposal(e, {**h, "score": s}, analysis["signature"])

    def judge(self, cmp: dict, node: dict) -> str:
        if self.acfg.shared_context or self.acfg.single_agent:
            return "supported" if cmp["overall_effect"] >= 0 else "falsified"
        return verdict(cmp)
