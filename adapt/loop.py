"""The multi-agent adaptation loop (paper III-C/D): independent restarts, run in lockstep.

Each round: the up-to-W active leaves each get an analysis (evidence -> hypotheses) and a revision
(c' = c + delta, recorded with its hypothesis and predicted effect before any rollout); each child
passes source/interface review and a sandboxed smoke rollout or is recorded ineligible; all eligible
children are scored on the adaptation split in ONE batch; each child is assessed against its parent
on the same instances and seeds through the attribution gate. Restarts advance round by round
together, so one batch holds the smoke rollouts, and one the scoring, of every restart's round;
each restart keeps its own seed and reasoner, and a rollout does not depend on what shares its
batch, so this is the same search as running the restarts one after another. The graph is saved
after every step, so ``--resume`` repeats at most the step that was interrupted.

Agents see only adaptation-split artefacts (``AgentView``); held-out test results are produced
after selection, under ``test/``, and never enter the graph or the agents' inputs.
"""

from __future__ import annotations

import hashlib
import shutil
from dataclasses import dataclass, replace
from pathlib import Path

from adahvla_jax.evaluate import executor_name
from adapt.assess import compare
from adapt.graph import RevisionGraph
from adapt.memory import AdaptationMemory
from adapt.review import review_all
from adapt.timing import PhaseTimer


@dataclass(frozen=True)
class AdaptConfig:
    budget: int = 16  # candidates 0..15, candidate 0 the initial harness
    width: int = 2  # W: active leaves
    depth: int = 4  # D: lineage depth within the task focus
    repeats: int = 3  # adaptation repeats per instance
    graph: bool = True  # --no-graph: flat history (always extend the latest candidate)
    select: str = "priority"  # priority | sr
    shared_context: bool = False
    single_agent: bool = False
    merge_evidence_hypotheses: bool = False


def _digest(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


class Restart:
    def __init__(self, rdir: Path, acfg: AdaptConfig, eval_cfg, initial: Path, agents, memory: AdaptationMemory,
                 log=print, timer: PhaseTimer | None = None):
        self.rdir, self.acfg, self.eval_cfg, self.agents, self.memory, self.log = rdir, acfg, eval_cfg, agents, memory, log
        self.timer = timer or PhaseTimer()
        (rdir / "candidates").mkdir(parents=True, exist_ok=True)
        gpath = rdir / "graph.json"
        if gpath.exists():
            self.graph = RevisionGraph.load(gpath)
        else:
            self.graph = RevisionGraph.create(gpath, {"adapt": acfg.__dict__})
            src = initial.read_text()
            self._add_candidate(src, parent=None, revision=None, hypothesis=None, edits=[])

    # ---- candidates -------------------------------------------------------------------------
    def source_path(self, node) -> Path:
        return self.rdir / node["source"]

    def adapt_dir(self, node) -> Path:
        return self.rdir / "adapt" / f"c{node['index']:02d}"

    def _add_candidate(self, source, parent, revision, hypothesis, edits, predicted=""):
        idx = len(self.graph.nodes)
        rel = f"candidates/c{idx:02d}.py"
        (self.rdir / rel).write_text(source)
        depth = 0 if parent is None else self.graph.nodes[parent]["depth"] + 1
        node = self.graph.add(parent=parent, source=rel, digest=_digest(source), revision=revision,
                              hypothesis=hypothesis, predicted_effect=predicted, edits=edits, depth=depth)
        node["review"] = {"eligible": True, "reason": "initial harness"} if parent is None else None
        self.graph.save()
        return node

    def unreviewed(self) -> list[dict]:
        return [n for n in self.graph.nodes if n["review"] is None]

    def set_review(self, node: dict, ok: bool, reason: str) -> None:
        node["review"] = {"eligible": ok, "reason": reason}
        if not ok:
            node["status"] = "ineligible"
        self.log(f"  c{node['index']:02d} <- c{node['parent']:02d} + {node['revision']} ({reason})")

    def pending(self) -> list[dict]:
        """Reviewed, eligible candidates waiting for their adaptation-split scores."""
        return [n for n in self.graph.nodes if n["status"] == "proposed" and n["review"] is not None]

    # ---- the loop ---------------------------------------------------------------------------
    def run(self) -> dict:
        return run_restarts([self], self.log)[0]

    def wants_more(self) -> bool:
        return not self.graph.data["done"] and len(self.graph.nodes) < self.acfg.budget

    def finish(self) -> dict:
        g = self.graph
        if not g.data["done"]:
            if hasattr(self.agents, "select"):  # a baseline chooses by its own rule (adapt.baselines)
                best = self.agents.select(g, self.acfg)
            else:
                best = g.best(self.acfg.select)
            g.data["selected"] = best["index"]
            g.data["done"] = True
            g.save()
        return g.nodes[g.data["selected"]]

    def record_scores(self, node: dict, r: dict) -> None:
        node["adapt"] = {"success_rate": r["success_rate"], "success_rate_sd": r["success_rate_sd"],
                         "successes": int(sum(bool(o["metrics"].get("success")) for o in r["per_instance"])),
                         "n": len(r["per_instance"]), "n_failed": r["n_failed"]}
        node["status"] = "evaluated"
        if node["parent"] is None:
            node["active"] = True

    def assess(self):
        with self.timer.phase("agents: assessment"):
            self._assess_pending()

    def _assess_pending(self):
        g = self.graph
        for n in g.nodes:
            if n["status"] != "evaluated" or n["parent"] is None or n["assessment"] is not None:
                continue
            parent = g.nodes[n["parent"]]
            cmp = compare(self.adapt_dir(parent) / "evidence", self.adapt_dir(n) / "evidence", n["hypothesis"]["tag"])
            v = self.agents.judge(cmp, n)
            cmp.pop("rows")
            n["assessment"] = {**cmp, "verdict": v}
            g.support(n["revision"], v)
            # extend on a targeted improvement or a newly exposed failure, never past a regression
            n["active"] = (v == "supported" or cmp["newly_exposed_failure"]) and not cmp["regressions"]
            self.memory.add({"id": str(self.adapt_dir(n).resolve()), "task": self.eval_cfg.env.suite,
                             "signature": n["hypothesis"]["signature"],
                             "revision": n["revision"], "hypothesis": n["hypothesis"]["hypothesis"],
                             "change": n["edits"], "verdict": v, "targeted_effect": cmp["targeted_effect"],
                             "overall_effect": cmp["overall_effect"],
                             "conditions": {"body": self.eval_cfg.env.body, "executor": executor_name(self.eval_cfg)},
                             "evidence": str(self.adapt_dir(n) / "evidence")
                             if not self.acfg.merge_evidence_hypotheses else ""})
            self.log(f"  c{n['index']:02d} ({n['revision']}): SR {n['adapt']['success_rate']:.2f}, "
                     f"triggered {cmp['n_triggered']}/{cmp['n']}, gated {cmp['n_gated']}, "
                     f"targeted {cmp['targeted_effect']:+d}, overall {cmp['overall_effect']:+d} -> {v}")
        self._limit_width()
        g.save()

    def _limit_width(self):
        active = sorted(self.graph.active(), key=RevisionGraph.priority, reverse=True)
        for n in active[self.acfg.width:]:
            n["active"] = False  # inactive lines stay resumable

    def _parents(self) -> list[dict]:
        g = self.graph
        if hasattr(self.agents, "parents"):  # a baseline search picks its own (adapt.baselines)
            return self.agents.parents(g, self.acfg)
        if not self.acfg.graph:  # flat history: always extend the latest evaluated candidate
            latest = [n for n in g.evaluated()][-1:]
            return [n for n in latest if not n.get("exhausted")] or \
                   [n for n in sorted(g.evaluated(), key=g.priority, reverse=True) if not n.get("exhausted")][:1]
        parents = [n for n in sorted(g.active(), key=g.priority, reverse=True)
                   if n["depth"] < self.acfg.depth and not n.get("exhausted")]
        if not parents:  # resume the best inactive line that still has ideas
            parents = [n for n in sorted(g.evaluated(), key=g.priority, reverse=True)
                       if not n.get("exhausted") and n["depth"] < self.acfg.depth][:1]
        return parents[: self.acfg.width]

    def propose(self) -> bool:
        with self.timer.phase("agents: analysis and revision"):
            return self._propose_round()

    def _propose_round(self) -> bool:
        g = self.graph
        g.data["round"] += 1
        proposed = False
        for parent in self._parents():
            if len(g.nodes) >= self.acfg.budget:
                break
            analysis = self.agents.analyse(self.adapt_dir(parent) / "evidence", g.tried(parent), self.memory)
            proposal = self.agents.revise(self.source_path(parent).read_text(), analysis, parent)
            if proposal is None:
                parent["exhausted"], parent["active"] = True, False
                why = getattr(self.agents, "last_abstain", "") or "nothing untested"
                self.log(f"  c{parent['index']:02d}: the revision agent abstains ({why})")
                continue
            try:
                from adapt.edit_space import apply_edits
                child_src = apply_edits(self.source_path(parent).read_text(), proposal["edits"])
            except ValueError as e:
                node = self._add_candidate(self.source_path(parent).read_text(), parent["index"],
                                           proposal["revision"], proposal["hypothesis"], proposal["edits"],
                                           proposal.get("predicted_effect", ""))
                node["status"], node["review"] = "ineligible", {"eligible": False, "reason": str(e)}
                g.save()
                proposed = True
                continue
            self._add_candidate(child_src, parent["index"], proposal["revision"], proposal["hypothesis"],
                                proposal["edits"], proposal.get("predicted_effect", ""))
            proposed = True
        g.save()
        return proposed


def _name(r: int, node: dict) -> str:
    return f"r{r}c{node['index']:02d}"


def review_round(restarts: list[Restart], log=print) -> None:
    """Review every restart's new candidates: static checks, then one batch of smoke rollouts."""
    todo = {_name(k, n): (r, n) for k, r in enumerate(restarts) for n in r.unreviewed()}
    if not todo:
        return
    with restarts[0].timer.phase("review (static + smoke rollouts)"):
        verdicts = review_all({k: r.source_path(n) for k, (r, n) in todo.items()}, restarts[0].eval_cfg,
                              seeds={k: r.eval_cfg.rollout.seed for k, (r, n) in todo.items()})
    for k, (r, n) in todo.items():
        r.set_review(n, *verdicts[k])
    for r in restarts:
        r.graph.save()


def score_round(restarts: list[Restart], log=print) -> None:
    """Score every restart's pending candidates on the adaptation split in ONE batch, each with its
    restart's seed and reasoner."""
    from adahvla_jax.evaluate import build_run
    todo = {_name(k, n): (r, n) for k, r in enumerate(restarts) for n in r.pending()}
    if not todo:
        return
    for r, n in todo.values():  # a step interrupted mid-batch is redone from scratch
        shutil.rmtree(r.adapt_dir(n), ignore_errors=True)
    first = restarts[0]
    cfg = replace(first.eval_cfg, split="adapt", rollout=replace(first.eval_cfg.rollout, repeats=first.acfg.repeats))
    labels = ", ".join(f"c{n['index']:02d}" if len(restarts) == 1 else k for k, (r, n) in todo.items())
    log(f"  scoring {labels} on the adaptation split in one batch")
    with first.timer.phase("scoring rollouts (adaptation split)"):
        res = build_run(cfg, reasoner=first.agents.reasoner).score(
            {k: r.source_path(n) for k, (r, n) in todo.items()}, {k: r.adapt_dir(n) for k, (r, n) in todo.items()},
            label=f"adapt split: {len(todo)} candidates", seeds={k: r.eval_cfg.rollout.seed for k, (r, n) in todo.items()},
            reasoners={k: r.agents.reasoner for k, (r, n) in todo.items()})
    for k, (r, n) in todo.items():
        r.record_scores(n, res[k])
    for r in restarts:
        r.graph.save()


def run_restarts(restarts: list[Restart], log=print) -> list[dict]:
    """Run independent restarts round by round together; returns each one's selected node."""
    live = list(restarts)
    while True:
        review_round(restarts, log)
        score_round(restarts, log)
        for r in restarts:
            r.assess()
        live = [r for r in live if r.wants_more() and r.propose()]
        if not live:
            break
    return [r.finish() for r in restarts]
