"""The multi-agent adaptation loop (paper III-C/D): independent restarts, run in lockstep.

Each round: the up-to-W active leaves each get an analysis (evidence -> hypotheses) and
``children_per_leaf`` revisions (c' = c + delta, each recorded with its hypothesis and predicted
effect before any rollout; a later one sees the earlier as tried); each child
passes source/interface review and a sandboxed smoke rollout or is recorded ineligible; all eligible
children are raced on the adaptation pool, ONE batch per stage (adapt.race); each child is assessed
against its parent on the same draws through the attribution gate. Restarts advance round by round
together, so one batch holds the smoke rollouts, and one the scoring, of every restart's round;
each restart keeps its own seed and reasoner, and a rollout does not depend on what shares its
batch, so this is the same search as running the restarts one after another. The graph is saved
after every step, so ``--resume`` repeats at most the step that was interrupted.

Agents see only adaptation-split artefacts (``AgentView``); held-out test results are produced
after selection, under ``test/``, and never enter the graph or the agents' inputs.
"""

from __future__ import annotations

import ast
import hashlib
import json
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
    budget: int = 16  # candidates 0..15, candidate 0 the initial harness; a child that never acted is not counted
    width: int = 2  # W: active leaves
    depth: int = 4  # D: lineage depth within the task focus
    repeats: int = 3  # adaptation draws per instance
    race: tuple = (24, 72, 240)  # the race's stages: pool prefixes (adapt.race); () = the whole pool at once
    min_gain: float = 0.02  # a child whose interval cannot reach this gain over its parent is dropped
    children_per_leaf: int = 2  # children each active leaf gets per round: more candidates share a race's batch
    graph: bool = True  # --no-graph: flat history (always extend the latest candidate)
    select: str = "priority"  # priority | sr
    shared_context: bool = False
    single_agent: bool = False
    merge_evidence_hypotheses: bool = False


MAX_DUPLICATES = 8  # proposals in a row that repeat an existing candidate before a slot is given up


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

    def ancestor(self, node: dict) -> int | None:
        """The nearest accepted ancestor of a child whose parent is not accepted (adapt.graph), which
        the race compares it with too (adapt.race.against_ancestor); None otherwise."""
        ok = {n["index"] for n in self.graph.accepted()}
        if node["parent"] is None or node["parent"] in ok:
            return None
        return next(n["index"] for n in self.graph.lineage(node)[1:] if n["index"] in ok)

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

    def spent(self) -> int:
        """Candidates that count against the budget: all but the children that never acted. A child
        whose shadow parent decided exactly as it did at every boundary of every rollout it had
        (u = 0 throughout, adapt.assess) rolled out as its parent on each of them: it tested
        nothing, as an edit that gives an existing candidate's program again tests nothing (which
        costs no rollout at all). At most budget - 1 such children go free, so a restart holds at
        most 2 x budget - 1 candidates."""
        inert = sum(1 for n in self.graph.nodes if never_acted(n))
        return len(self.graph.nodes) - min(inert, self.acfg.budget - 1)

    def wants_more(self) -> bool:
        return not self.graph.data["done"] and self.spent() < self.acfg.budget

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
        race = (node.get("race") or [{}])[-1]
        parent = self.graph.nodes[node["parent"]] if node["parent"] is not None else None
        node["adapt"] = {"success_rate": r["success_rate"], "success_rate_sd": r["success_rate_sd"],
                         "successes": int(sum(bool(o["metrics"].get("success")) for o in r["per_instance"])),
                         "n": len(r["per_instance"]), "n_failed": r["n_failed"],
                         # the estimated SR gain over the initial harness, summed over the lineage's races
                         "gain": 0.0 if parent is None else parent["adapt"]["gain"] + race.get("diff", 0.0)}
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
            cmp = compare(self.adapt_dir(parent) / "evidence", self.adapt_dir(n) / "evidence", n["hypothesis"])
            v = self.agents.judge(cmp, n)
            cmp.pop("rows")
            n["assessment"] = {**cmp, "verdict": v}
            g.support(n["revision"], v)
            # extend on a targeted improvement or a newly exposed failure, never past a regression
            race = (n.get("race") or [{}])[-1].get("call")
            n["assessment"]["race"] = race
            n["active"] = (v == "supported" or cmp["newly_exposed_failure"]) and race not in ("worse", "futile")
            from adahvla_jax.replay import ROWS
            if not n["active"]:  # never a parent: no child will replay its recorded rows (adahvla_jax.replay)
                shutil.rmtree(self.adapt_dir(n) / ROWS, ignore_errors=True)
            self.memory.add({"id": str(self.adapt_dir(n).resolve()), "task": self.eval_cfg.env.suite,
                             "signature": n["hypothesis"]["signature"],
                             "revision": n["revision"], "hypothesis": n["hypothesis"]["hypothesis"],
                             "change": n["edits"], "verdict": v, "targeted_effect": cmp["targeted_effect"],
                             "overall_effect": cmp["overall_effect"],
                             "conditions": {"body": self.eval_cfg.env.body, "executor": executor_name(self.eval_cfg)},
                             "evidence": str(self.adapt_dir(n) / "evidence")
                             if not self.acfg.merge_evidence_hypotheses else ""})
            rc = (n.get("race") or [{}])[-1]
            self.log(f"  c{n['index']:02d} ({n['revision']}): race {rc.get('call')} at {rc.get('n')} instances, "
                     f"{100 * rc.get('diff', 0):+.1f} [{100 * rc.get('low', 0):+.1f}, {100 * rc.get('high', 0):+.1f}], "
                     f"triggered {cmp['n_triggered']}/{cmp['n']} {cmp['moved_families'] or ''}, gated {cmp['n_gated']}, "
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
        known = {_shape(self.source_path(n).read_text()): n["index"] for n in g.nodes}
        for parent in [p for p in self._parents() for _ in range(self.acfg.children_per_leaf)]:
            if self.spent() >= self.acfg.budget or parent.get("exhausted"):
                continue
            analysis = self.agents.analyse(self.adapt_dir(parent) / "evidence", g.tried(parent), self.memory)
            got = self._revise(parent, analysis, known)
            if got is None:
                continue
            proposal, child_src, error = got
            node = self._add_candidate(child_src, parent["index"], proposal["revision"], proposal["hypothesis"],
                                       proposal["edits"], proposal.get("predicted_effect", ""))
            if error:
                node["status"], node["review"] = "ineligible", {"eligible": False, "reason": error}
            else:
                known[_shape(child_src)] = node["index"]
            proposed = True
        g.save()
        return proposed

    def _revise(self, parent: dict, analysis: dict, known: dict):
        """The revision agent's next proposal for ``parent`` whose harness is not already a candidate
        of this restart (an edit that gives an existing candidate's program again, e.g. a swap back
        to an earlier sibling, is recorded on the parent as tried and costs no rollout), as
        (proposal, child source, apply error or ""); None when the agent abstains."""
        from adapt.edit_space import apply_edits
        src = self.source_path(parent).read_text()
        for _ in range(MAX_DUPLICATES + 1):
            proposal = self.agents.revise(src, analysis, parent)
            if proposal is None:
                parent["exhausted"], parent["active"] = True, False
                why = getattr(self.agents, "last_abstain", "") or "nothing untested"
                self.log(f"  c{parent['index']:02d}: the revision agent abstains ({why})")
                return None
            try:
                child_src = apply_edits(src, proposal["edits"])
            except ValueError as e:
                return proposal, src, str(e)
            twin = known.get(_shape(child_src))
            if twin is None:
                return proposal, child_src, ""
            self.log(f"  c{parent['index']:02d} + {proposal['revision']}: the harness of c{twin:02d} again; not scored")
            parent.setdefault("duplicates", []).append(proposal["revision"])
            analysis["tried"] = sorted(set(analysis["tried"]) | {proposal["revision"]})
        return None


def never_acted(node: dict) -> bool:
    """An assessed child that never acted: no rollout of it diverged from its shadow parent."""
    a = node.get("assessment") or {}
    return node.get("parent") is not None and a.get("n", 0) > 0 and a.get("n_triggered") == 0


def _shape(source: str) -> str:
    """A harness's program without its comments and layout (its AST), to recognise a candidate
    that an edit gives again."""
    try:
        return ast.dump(ast.parse(source))
    except SyntaxError:
        return source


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
    """Race every restart's pending candidates on the adaptation pool in ONE batch per stage, each
    with its restart's seed and reasoner, each child beside its parent as a shadow (attribution),
    the parents (and, for a child of an unaccepted parent, its nearest accepted ancestor) extended
    to the draws their children reach (adapt.race)."""
    from adahvla_jax.evaluate import build_run
    from adapt.race import acted, against_ancestor, decide, merge_stage, scored_rows, stages
    todo = {_name(k, n): (k, r, n) for k, r in enumerate(restarts) for n in r.pending()}
    if not todo:
        return
    ancestor = {name: r.ancestor(n) for name, (_, r, n) in todo.items()}  # where the parent is not accepted
    for _, r, n in todo.values():  # a step interrupted mid-batch is redone from scratch
        shutil.rmtree(r.adapt_dir(n), ignore_errors=True)
        n.pop("race", None)
    first = restarts[0]
    cfg = replace(first.eval_cfg, split="adapt",  # rows recorded: a later child replays its parent's (adahvla_jax.replay)
                  rollout=replace(first.eval_cfg.rollout, repeats=first.acfg.repeats, record_rows=True))
    run = build_run(cfg, reasoner=first.agents.reasoner)
    pool = run.instance_ids()
    sizes = stages(len(pool), first.acfg.race)
    alive = dict(todo)
    for k, size in enumerate(sizes):
        prefix = pool[:size]
        jobs = {}  # name -> (restart, node, the prefix's instances it lacks)
        for name, (ri, r, n) in alive.items():
            above = [r.graph.nodes[i] for i in (n["parent"], ancestor[name]) if i is not None]
            for node in [n] + above:
                have = scored_rows(r.adapt_dir(node))
                missing = [i for i in prefix if i not in have]
                if missing:
                    jobs[_name(ri, node)] = (r, node, missing)
        if jobs:
            labels = ", ".join(k2 for k2 in jobs)
            log(f"  race stage {k + 1}/{len(sizes)} ({size} of {len(pool)} instances): scoring {labels}")
            with first.timer.phase("scoring rollouts (adaptation split)"):
                run.score({k2: r.source_path(n) for k2, (r, n, _) in jobs.items()},
                          {k2: r.adapt_dir(n) / f"stage{k}" for k2, (r, n, _) in jobs.items()},
                          label=f"adapt pool, stage {k + 1}: {len(jobs)} candidates",
                          seeds={k2: r.eval_cfg.rollout.seed for k2, (r, n, _) in jobs.items()},
                          reasoners={k2: r.agents.reasoner for k2, (r, n, _) in jobs.items()},
                          shadows={k2: r.source_path(r.graph.nodes[n["parent"]]) for k2, (r, n, _) in jobs.items()
                                   if n["parent"] is not None},  # attribution: each child's parent beside it
                          shadow_records={k2: r.adapt_dir(r.graph.nodes[n["parent"]]) for k2, (r, n, _) in jobs.items()
                                          if n["parent"] is not None},  # ... or its rollouts there, replayed
                          instances={k2: missing for k2, (_, _, missing) in jobs.items()})
            for r, n, _ in jobs.values():
                merge_stage(r.adapt_dir(n) / f"stage{k}", r.adapt_dir(n))
        for name, (ri, r, n) in list(alive.items()):
            if n["parent"] is None:
                alive.pop(name)  # the initial candidate has nothing to race against
                continue
            keep = set(prefix)
            rows_of = lambda node: {i: d for i, d in scored_rows(r.adapt_dir(node)).items() if i in keep}  # noqa: E731
            last, n_acted = k == len(sizes) - 1, acted(r.adapt_dir(n), keep)
            judge = lambda above: decide(rows_of(r.graph.nodes[above]), rows_of(n), len(sizes), last,  # noqa: E731
                                         first.acfg.min_gain, n_acted, first=k == 0)
            call = judge(n["parent"])
            if ancestor[name] is not None:
                call = against_ancestor(call, ancestor[name], judge(ancestor[name]), last)
            n.setdefault("race", []).append(call)
            if call["call"] != "continue":
                alive.pop(name)
    for _, r, n in todo.values():
        res = json.loads((r.adapt_dir(n) / "results.json").read_text())
        r.record_scores(n, res)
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
    from adahvla_jax.replay import ROWS
    for r in restarts:  # the recorded rows served the race's children: the run folder keeps the evidence
        for n in r.graph.nodes:
            shutil.rmtree(r.adapt_dir(n) / ROWS, ignore_errors=True)
    return [r.finish() for r in restarts]
