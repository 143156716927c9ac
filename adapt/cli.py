"""Multi-agent harness adaptation.

    python -m adahvla_jax.adapt --suite navila-lh                                  # offline agents, defaults
    python -m adahvla_jax.adapt --suite navila-lh --agents llm --base-url http://host:port/v1 --model M
    python -m adahvla_jax.adapt --suite navila-lh --restarts 3 --out runs/nav      # paper protocol
    python -m adahvla_jax.adapt --resume runs/nav                                  # after an interruption

The run folder holds every candidate's source, the revision graph, all adaptation evidence, the
selected harness with its held-out test results (selected.json), and report.html.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import asdict, replace
from pathlib import Path

from adahvla_jax.cli import (add_cache_option, add_evidence_frames_option, add_processes_option, add_reasoner_options,
                             add_spend_option, parse_seeds, positive_int)
from adahvla_jax.interrupt import catch as catch_interrupt, check as check_interrupt
from adapt.graph import atomic_write
from adapt.run_folder import _check_earlier_run, _resume_args, saved_args, where_it_resumes


def build_parser():
    ap = argparse.ArgumentParser(prog="python -m adahvla_jax.adapt", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", default="navila-lh", help="suite name (navila-lh, arena-lh-l1, arena-lh-l2)")
    ap.add_argument("--world", action="append", default=[], metavar="MODULE:ATTR",
                    help="register your own world spec (an adahvla_jax.worlds.World) first; repeatable")
    ap.add_argument("--out", default="runs/adapt", help="run folder (default runs/adapt)")
    ap.add_argument("--resume", type=Path, default=None, help="continue the run in this folder exactly")
    ap.add_argument("--restarts", type=positive_int, default=1, help="independent adaptation runs (paper: 3)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--budget", type=positive_int, default=16,
                    help="candidates per restart, initial included; a child that never acted is not counted "
                         "(at most budget - 1 go free)")
    ap.add_argument("--width", type=positive_int, default=2, help="W: active leaves")
    ap.add_argument("--depth", type=positive_int, default=4, help="D: lineage depth")
    ap.add_argument("--repeats", type=positive_int, default=1,
                    help="adaptation draws per pool instance (default 1: the pool's instances are the draws "
                         "that matter; docs/statistics.md)")
    ap.add_argument("--children-per-leaf", type=positive_int, default=2,
                    help="revisions each active leaf gets per round, raced in one batch (default 2)")
    ap.add_argument("--race", type=parse_seeds, default=(24, 72, 240), metavar="N,N,...",
                    help="the race's stages: each round's children are scored on these prefixes of the "
                         "adaptation pool and dropped or promoted between them by their paired interval "
                         "against their parent (adapt.race; default 24,72,240; prefixes past the pool's "
                         "size are the pool)")
    ap.add_argument("--min-gain", type=float, default=0.02,
                    help="a child whose interval cannot reach this SR gain over its parent is dropped (default 0.02)")
    ap.add_argument("--test-repeats", type=positive_int, default=3, help="held-out repeats for the selected harness")
    ap.add_argument("--test-seeds", type=parse_seeds, default=(), metavar="S,S,...",
                    help="seeds of the held-out table (selected, Initial, Single VLA, ceiling), each at "
                         "--test-repeats (default: --seed)")
    ap.add_argument("--design", action="store_true",
                    help="design mode: search and race on the adaptation split only; no held-out rollout is run "
                         "and no test figure is written or printed (tune with it; freeze the design; then run "
                         "without it once)")
    ap.add_argument("--report-test-repeats", type=int, default=0,
                    help="held-out repeats for every other candidate, for the report's SR-per-candidate plot "
                         "(default 0: only the table's rows are tested)")
    ap.add_argument("--agents", choices=("offline", "offline-catalogue", "random", "hill", "llm"), default="offline",
                    help="offline: ranked search of the edit space generated from the harness; offline-catalogue: "
                         "the hand-written catalogue; random, hill: baselines over the same space")
    ap.add_argument("--base-url", default="")
    ap.add_argument("--model", default="")
    ap.add_argument("--api-key-env", default="OPENAI_API_KEY",
                    help="environment variable holding the key of --base-url (the agents' and --reasoner openai's)")
    add_spend_option(ap)
    ap.add_argument("--llm-timeout", type=float, default=120.0, help="seconds per agent HTTP attempt")
    ap.add_argument("--llm-retries", type=int, default=2, help="further agent attempts after a failed one "
                    "(none after HTTP 400/401/403/404)")
    ap.add_argument("--llm-max-tokens", type=int, default=4096, help="max_tokens of one agent reply")
    ap.add_argument("--allow-weak-sandbox", action="store_true",
                    help="let --agents llm run its unreviewed harness code where the bwrap sandbox cannot start")
    ap.add_argument("--memory", type=Path, default=None,
                    help="adaptation memory folder shared across runs and restarts (default: each restart "
                         "keeps its own, so restarts are independent)")
    ap.add_argument("--harness", default="initial", help="candidate 0")
    ap.add_argument("--executor", default="", help="registered executor name or module:attr (default: the "
                    "suite's: navila-procedural, arena-procedural-high)")
    ap.add_argument("--body", choices=("base", "go2"), default="base")
    ap.add_argument("--backend", choices=("mjx", "mujoco"), default=None)
    add_reasoner_options(ap)
    ap.add_argument("--no-graph", action="store_true", help="ablation: flat history")
    ap.add_argument("--select", choices=("priority", "sr"), default="priority",
                    help="priority (default): the best-scoring candidate the assessment accepted; ablation sr: the best "
                         "adaptation SR, whatever its assessment")
    ap.add_argument("--shared-context", action="store_true", help="ablation: one context for all roles")
    ap.add_argument("--single-agent", action="store_true", help="ablation: one agent does every role")
    ap.add_argument("--merge-evidence-hypotheses", action="store_true",
                    help="ablation: observations and explanations in one list")
    ap.add_argument("--no-progress", action="store_true", help="no progress bars (the log lines stay)")
    add_cache_option(ap)
    add_processes_option(ap)
    add_evidence_frames_option(ap, levels=("decisions", "frames"))  # the agents read the decisions
    return ap


def _configs(args):
    from adahvla_jax.config import EnvConfig, EvalConfig, ExecutorConfig, HarnessConfig, RolloutConfig
    from adapt.loop import AdaptConfig
    from envs_mjx.physics import default_backend
    acfg = AdaptConfig(budget=args.budget, width=args.width, depth=args.depth, repeats=args.repeats,
                       race=tuple(args.race), min_gain=args.min_gain, children_per_leaf=args.children_per_leaf,
                       graph=not args.no_graph, select=args.select, shared_context=args.shared_context,
                       single_agent=args.single_agent, merge_evidence_hypotheses=args.merge_evidence_hypotheses)
    ecfg = EvalConfig(env=EnvConfig(suite=args.suite, body=args.body, backend=args.backend or default_backend()),
                      executor=ExecutorConfig(name=args.executor), harness=HarnessConfig(
                          reasoner=args.reasoner, reasoner_error=args.reasoner_error, reasoner_skill=args.reasoner_skill,
                          base_url=args.base_url, model=args.model),
                      rollout=RolloutConfig(seed=args.seed, local_processes=args.local_processes, max_batch=args.max_batch,
                                            evidence_frames=args.evidence_frames,
                                            evidence=getattr(args, "evidence", "frames")))
    return acfg, ecfg


def check_suite_version(out: Path, version: str) -> None:
    """A run folder's adaptation results name the suite version they were scored on; going on with
    another version would score later candidates on another adaptation split."""
    for f in sorted(out.glob("restart_*/adapt/c*/results.json"))[:1]:
        made = json.loads(f.read_text()).get("suite")
        if made != version:
            raise ValueError(f"{out} was adapted on suite {made!r}, this checkout has {version!r} (another "
                             f"adaptation split); resume it on a checkout of {made!r}, or start a new run folder")


def run(args, key: str | None = None, budget=None) -> dict:
    """The whole job; ``key`` is the API key (never written anywhere), ``budget`` the run's one
    spend cap (harness.llm.TokenBudget) shared by the reasoners and the agents."""
    from adahvla_jax.config import to_json
    from adahvla_jax.evaluate import build_run, make_reasoner
    from adapt.loop import Restart, run_restarts
    from adapt.memory import AdaptationMemory
    from adapt.report import write_report
    from adapt.timing import PhaseTimer
    from harness.llm import TokenBudget, share_budget
    budget = budget or TokenBudget(None)
    timer = PhaseTimer()
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    if args.design and args.report_test_repeats:
        raise ValueError("--report-test-repeats needs the held-out test, which --design leaves out")
    if args.report_test_repeats > args.test_repeats:
        raise ValueError(f"--report-test-repeats {args.report_test_repeats} exceeds --test-repeats "
                         f"{args.test_repeats}: the per-candidate curve reuses the table's draws")
    acfg, ecfg = _configs(args)
    shared = AdaptationMemory(args.memory) if args.memory else None
    with timer.phase("start-up (world, suite, executor)"):
        base = build_run(ecfg, key, prestart=True)  # resolves the world, suite, executor: bad input fails here, before any rollout
    share_budget(budget, base.reasoner)
    check_suite_version(out, base.suite["version"])
    # written once the start has succeeded: a run that failed at start leaves nothing a rerun would overwrite
    atomic_write(out / "config.json", json.dumps({"args": saved_args(args), "adapt": asdict(acfg),
                                                 "eval": to_json(ecfg)}, indent=1))
    initial = base.harness(args.harness)
    restarts = []
    for k in range(args.restarts):
        seed = args.seed + k
        rcfg = replace(ecfg, rollout=replace(ecfg.rollout, seed=seed))
        rdir = out / f"restart_{k}"
        reasoner = make_reasoner(rcfg, base.world, key, seed=seed)
        agents = _agents(args, acfg, reasoner, rdir / "calls.jsonl", seed, key=key, budget=budget,
                         prompts=base.world.agent_prompts or base.world.name)
        share_budget(budget, reasoner, agents)
        print(f"restart {k} (seed {seed}): {rdir}", flush=True)
        restarts.append(Restart(rdir, acfg, rcfg, initial, agents, shared or AdaptationMemory(rdir / "memory"),
                                log=(lambda msg, k=k: print(f"[r{k}] {msg.strip()}" if args.restarts > 1 else msg,
                                                            flush=True)), timer=timer))
    bests = run_restarts(restarts, lambda msg: print(msg, flush=True))
    if args.design:
        return _design_selection(args, restarts, bests, timer)
    with timer.phase("test rollouts (held-out split)"):
        _score_test(restarts, bests, args, base, key, budget)
    selected = []
    for k, (restart, best) in enumerate(zip(restarts, bests)):
        rdir = restart.rdir
        res = json.loads((rdir / "test" / f"c{best['index']:02d}" / "results.json").read_text())
        doc = {**_choice(args, k, restart, best, timer), "success_rate": res["success_rate"],
               "success_rate_sd": res["success_rate_sd"], "test": {k2: res[k2] for k2 in (
                   *res["metrics"][1:], "n_rollouts", "n_failed")}}
        atomic_write(rdir / "selected.json", json.dumps(doc, indent=1))
        print(f"restart {k}: selected c{best['index']:02d} {doc['revision_chain']}: test SR {res['success_rate']:.3f}",
              flush=True)
        selected.append(doc)
    import numpy as np
    srs = [d["success_rate"] for d in selected]
    top = {"success_rate": float(np.mean(srs)), "success_rate_sd": float(np.std(srs, ddof=1)) if len(srs) > 1 else 0.0,
           "restarts": selected, "split": "test", "suite": args.suite,
           "reference": _reference(args.out, restarts, bests)}
    atomic_write(out / "selected.json", json.dumps(top, indent=1))
    with timer.phase("report (paths plot, figures, html)"):
        if base.world.compare_plot:
            _baseline_paths(out, base, selected[0], key, budget)
        timer.save(out / "timings.json")
        write_report(out)
    timer.save(out / "timings.json")
    return top


def _choice(args, k: int, restart, best: dict, timer) -> dict:
    """What selected.json says of a restart's choice, held-out figures aside."""
    from harness.llm import summarize_calls
    return {"restart": k, "seed": args.seed + k, "candidate": best["index"], "source": str(restart.source_path(best)),
            "revision_chain": [n["revision"] for n in reversed(restart.graph.lineage(best)) if n["revision"]],
            "adapt_success_rate": best["adapt"]["success_rate"], "wall_seconds": round(timer.to_json()["wall_s"], 1),
            "agent_calls": summarize_calls(restart.rdir / "calls.jsonl")}


def _design_selection(args, restarts, bests, timer) -> dict:
    """--design: each restart's choice with its adaptation figures and race only; nothing held out
    is rolled out, written or printed."""
    from adapt.report import write_report
    selected = []
    for k, (restart, best) in enumerate(zip(restarts, bests)):
        doc = {**_choice(args, k, restart, best, timer), "adapt": best["adapt"], "race": best.get("race", [])}
        atomic_write(restart.rdir / "selected.json", json.dumps(doc, indent=1))
        print(f"restart {k}: selected c{best['index']:02d} {doc['revision_chain']}: adaptation SR "
              f"{best['adapt']['success_rate']:.3f} (design mode: no held-out test)", flush=True)
        selected.append(doc)
    top = {"design": True, "split": "adapt", "suite": args.suite, "restarts": selected}
    atomic_write(args.out / "selected.json", json.dumps(top, indent=1))
    with timer.phase("report (paths plot, figures, html)"):
        timer.save(args.out / "timings.json")
        write_report(args.out)
    timer.save(args.out / "timings.json")
    return top


def held_out_draws(args) -> list[tuple[int, int]]:
    """The draws (seed, repeat) of the user's table on the test split: --test-seeds (default --seed)
    x --test-repeats; the per-candidate curve uses its first seed at --report-test-repeats."""
    return [(s, r) for s in (args.test_seeds or (args.seed,)) for r in range(args.test_repeats)]


def _score_test(restarts, bests, args, base, key=None, budget=None) -> None:
    """The held-out test, after selection and outside everything the agents see, in ONE batch: the
    user's table -- each restart's selected harness, the Initial Harness, the Single VLA and the
    oracle ceiling -- on the same draws (held_out_draws), and, with --report-test-repeats, every other
    evaluated candidate for the report's SR per candidate. All with the evaluation's own seeds and
    reasoner, so the restarts' figures differ only by the harness each selected; a source that
    several rows share is rolled out once, at the most draws any of them needs."""
    from adahvla_jax.evaluate import build_run
    table, curve = held_out_draws(args), [(table[0][0], r) for r in range(args.report_test_repeats)]
    wanted = [(restarts[0].rdir / "test" / "c00", restarts[0].source_path(restarts[0].graph.nodes[0]), table)]
    for r, best in zip(restarts, bests):
        wanted.append((r.rdir / "test" / f"c{best['index']:02d}", r.source_path(best), table))
        if curve:
            wanted += [(r.rdir / "test" / f"all_c{n['index']:02d}", r.source_path(n), curve)
                       for n in r.graph.evaluated()]
    todo: dict = {}  # digest -> [(folder, source path, draws)], the most draws first
    for folder, src, draws in wanted:
        if not (folder / "results.json").exists() and all(folder != f for f, _, _ in todo.get(_digest_of(src), [])):
            todo.setdefault(_digest_of(src), []).append((folder, src, draws))
    for group in todo.values():
        group.sort(key=lambda x: -len(x[2]))
    cfg = replace(base.config, split="test", rollout=replace(base.config.rollout, seed=table[0][0], seeds=tuple(
        dict.fromkeys(s for s, _ in table)), repeats=args.test_repeats))
    run = build_run(cfg, key)
    if budget is not None:
        from harness.llm import share_budget
        share_budget(budget, run.reasoner)
    cands, outs, seeds, repeats, reasoners = {}, {}, {}, {}, {}
    for i, group in enumerate(todo.values()):
        folder, src, draws = group[0]
        cands[f"t{i:02d}"], outs[f"t{i:02d}"] = src, folder
        if draws is not table:  # a curve-only source: its first seed, fewer repeats
            seeds[f"t{i:02d}"], repeats[f"t{i:02d}"] = draws[0][0], len(draws)
    for name, (src, reasoner) in _baselines(args, base, restarts[0]).items():  # in the same batch, at the table's draws
        folder = args.out / "baselines" / f"test_{name}"
        if not (folder / "results.json").exists():
            cands[name], outs[name] = src, folder
            if reasoner is not None:
                reasoners[name] = reasoner
    if cands:
        run.score(cands, outs, label=f"test split: {len(cands)} distinct harnesses and baselines",
                  seeds=seeds, repeats=repeats, reasoners=reasoners,
                  follow={t: "t00" for t in cands if t.startswith("t") and t != "t00"})  # t00: the Initial Harness
    for group in todo.values():
        first = group[0][0]
        for folder, _, draws in group[1:]:  # the same source and draws: the same rollouts, draw for draw
            _subset(first, folder, draws)


def _baselines(args, base, first) -> dict:
    """The user's reference rows on the test split: the Single VLA and the oracle ceiling (the
    Initial Harness with the privileged reasoner made error-free)."""
    from adahvla_jax.evaluate import make_reasoner
    from adahvla_jax.worlds import ORACLE
    out = {"single-vla": (base.harness("single-vla"), None)}
    if ORACLE in base.world.reasoners:
        cfg = replace(base.config, harness=replace(base.config.harness, reasoner=ORACLE, reasoner_error=0.0))
        out["oracle"] = (first.source_path(first.graph.nodes[0]), make_reasoner(cfg, base.world, seed=args.seed))
    return out


REFERENCE_PAIRS = (("Single VLA", "Initial"), ("Initial", "Adapted"), ("Single VLA", "Adapted"),
                   ("Adapted", "oracle ceiling"))


def _reference(out: Path, restarts, bests) -> dict:
    """Single VLA, Initial, Adapted (each draw's success pooled over restarts) and the oracle ceiling
    on the test split: each SR with its 95 % interval over instances and draws, and the paired
    differences over identical (instance, seed, repeat) draws (adahvla_jax.stats). A pair scored
    at other draws (a run folder from an older version) is recorded as refused, with the reason."""
    from adahvla_jax.stats import DrawMismatch, bootstrap_sr, paired_difference, pooled, rows

    def load(folder: Path):
        f = folder / "results.json"
        return rows(json.loads(f.read_text())["per_instance"]) if f.exists() else None
    table = {"Single VLA": load(out / "baselines" / "test_single-vla"),
             "Initial": load(restarts[0].rdir / "test" / "c00"),
             "Adapted": pooled([load(r.rdir / "test" / f"c{b['index']:02d}") for r, b in zip(restarts, bests)]),
             "oracle ceiling": load(out / "baselines" / "test_oracle")}
    table = {k: v for k, v in table.items() if v}
    srs = {k: {"success_rate": b["diff"], "low": b["low"], "high": b["high"], "n": b["n"], "draws": b["draws"]}
           for k, b in ((k, bootstrap_sr(v)) for k, v in table.items())}
    diffs = {}
    for a, b in REFERENCE_PAIRS:
        if a in table and b in table:
            try:
                diffs[f"{b} - {a}"] = paired_difference(table[a], table[b], what=f"{a} and {b}")
            except DrawMismatch as e:
                diffs[f"{b} - {a}"] = {"refused": str(e)}
    return {"success_rate": srs, "differences": diffs}


def print_reference(ref: dict, restarts: int) -> None:
    """The table the user came for: each row's test SR with its interval, the paired differences."""
    print(f"\nheld-out test ({restarts} restart(s) pooled for Adapted; 95 % intervals over instances and draws):")
    for k, r in ref["success_rate"].items():
        print(f"  {k:<16} {100 * r['success_rate']:5.1f} % [{100 * r['low']:5.1f}, {100 * r['high']:5.1f}]"
              f"  ({r['n']} instances x {r['draws']} draws)")
    for k, d in ref["differences"].items():
        if "refused" in d:
            print(f"  {k:<28} refused: {d['refused']}")
        else:
            print(f"  {k:<28} {100 * d['diff']:+5.1f} [{100 * d['low']:+5.1f}, {100 * d['high']:+5.1f}]"
                  f"  {'excludes 0' if d['excludes_zero'] else 'holds 0'}")


def _subset(src: Path, dst: Path, draws: list) -> None:
    """dst's results: src's rollouts at ``draws`` (and their evidence)."""
    import re
    import shutil

    from adahvla_jax.engine import Outcome
    from adahvla_jax.stats import draw_of
    from adahvla_jax.summary import summarize
    from adahvla_jax.worlds import get_world
    shutil.rmtree(dst, ignore_errors=True)
    (dst / "evidence").mkdir(parents=True)
    res = json.loads((src / "results.json").read_text())
    keep = set(draws)
    outcomes = [Outcome(**o) for o in res["per_instance"] if draw_of(o) in keep]
    res = {**res, **summarize(outcomes, len({r for _, r in keep}), get_world(res["world"]).metric_keys())}
    res["config"]["rollout"].update(seed=draws[0][0], seeds=sorted({s for s, _ in keep}), repeats=len({r for _, r in keep}))
    for f in (src / "evidence").glob("*.msgpack"):
        m = re.search(r"_s(\d+)_r(\d+)\.msgpack$", f.name)
        if m and (int(m.group(1)), int(m.group(2))) in keep:
            try:  # the same rollout's evidence: a hard link, not a second copy (evidence is never rewritten in place)
                os.link(f, dst / "evidence" / f.name)
            except OSError:
                shutil.copy2(f, dst / "evidence" / f.name)
    atomic_write(dst / "results.json", json.dumps(res, indent=1))


def _digest_of(path: Path) -> str:
    from harness.sandbox import revision_digest
    return revision_digest(Path(path).read_text())


def _baseline_paths(out: Path, base, first: dict, key=None, budget=None) -> None:
    """Single VLA, Initial and the adapted harness on the same test instances, in the world's plot."""
    from adahvla_jax.evaluate import build_run
    from adahvla_jax.worlds import load
    cfg = replace(base.config, split="test", limit=3, rollout=replace(base.config.rollout, repeats=1))
    run = build_run(cfg, key)
    if budget is not None:
        from harness.llm import share_budget
        share_budget(budget, run.reasoner)
    r0 = out / "restart_0"
    runs = {"Single VLA": out / "baselines" / "single-vla", "Initial": out / "baselines" / "initial",
            "Adapted": out / "baselines" / "adapted"}
    sources = {"Single VLA": run.harness("single-vla"), "Initial": r0 / "candidates" / "c00.py",
               "Adapted": Path(first["source"])}
    todo = {k: v for k, v in sources.items() if not (runs[k] / "results.json").exists()}
    if todo:
        run.score(todo, {k: runs[k] for k in todo}, label="baselines for the paths plot")
    load(base.world.compare_plot)(out, run.suite, run.instance_ids(), runs)


def _agents(args, acfg, reasoner, calls_path=None, seed: int | None = None, key: str | None = None, budget=None,
            prompts: str = "navigation"):
    if args.agents != "llm":
        from adapt.search_agents import offline_agents
        return offline_agents(args.agents, acfg, reasoner, seed=args.seed if seed is None else seed)
    from adapt.llm_agents import LLMAgents
    if not args.base_url or not args.model:
        raise ValueError("--agents llm needs --base-url and --model")
    if budget is not None and budget.cap is not None and budget.cap < args.llm_max_tokens:
        raise ValueError(f"--max-tokens-total {budget.cap} is below one agent call's --llm-max-tokens "
                         f"{args.llm_max_tokens}: no call could be made")
    return LLMAgents(acfg, reasoner, args.base_url, args.model, key if key is not None else
                     os.environ.get(args.api_key_env), max_tokens_total=None if budget else args.max_tokens_total or None,
                     calls_path=calls_path, timeout_s=args.llm_timeout, retries=args.llm_retries,
                     max_tokens=args.llm_max_tokens, budget=budget, prompts=prompts)


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.no_progress:
        from adahvla_jax.progress import disable
        disable()
    catch_interrupt()
    try:
        rc = _main(ap, args)
        check_interrupt()  # one that was raised where it was dropped: the work did not stop, but it was asked to
        return rc
    except KeyboardInterrupt:  # also during start-up (imports, JAX compiles)
        out = args.resume or args.out
        if (Path(out) / "config.json").exists():
            print(f"\ninterrupted; what was scored is kept: continue with `python -m adahvla_jax.adapt --resume {out}`",
                  file=sys.stderr, flush=True)
        else:
            print("\ninterrupted before the run started; nothing to resume: run the same command again",
                  file=sys.stderr, flush=True)
        return 130


def _main(ap, args) -> int:
    resuming = args.resume is not None
    if resuming:
        try:
            args = _resume_args(ap, args.resume)
        except (ValueError, KeyError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    if args.agents == "llm":
        from harness.sandbox import WeakSandboxError, require_strong_sandbox
        try:
            require_strong_sandbox(args.allow_weak_sandbox)
        except WeakSandboxError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    from envs_mjx.jax_setup import compilation_cache, prepare_jax
    prepare_jax()
    compilation_cache(args.jax_cache)
    from adahvla_jax.cli import check_out, register_worlds, spend_budget
    from harness.api import ReasonerFatal
    try:
        register_worlds(args.world)
        args.out = check_out(args.out)
        if resuming:
            print(where_it_resumes(args.out), flush=True)
        else:
            _check_earlier_run(args)
        top = run(args, os.environ.get(args.api_key_env), spend_budget(args))
    except (ValueError, FileNotFoundError, ImportError, AttributeError, ReasonerFatal) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if "reference" in top:
        print_reference(top["reference"], len(top["restarts"]))
    print(f"report: {args.out / 'report.html'}")
    return 0
