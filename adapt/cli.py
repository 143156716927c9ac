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
                             positive_int)
from adapt.graph import atomic_write


def build_parser():
    ap = argparse.ArgumentParser(prog="python -m adahvla_jax.adapt", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", default="navila-lh", help="suite name (navila-lh, arena-lh-l1, arena-lh-l2)")
    ap.add_argument("--world", action="append", default=[], metavar="MODULE:ATTR",
                    help="register your own world spec (an adahvla_jax.worlds.World) first; repeatable")
    ap.add_argument("--out", type=Path, default=Path("runs/adapt"), help="run folder (default runs/adapt)")
    ap.add_argument("--resume", type=Path, default=None, help="continue the run in this folder exactly")
    ap.add_argument("--restarts", type=positive_int, default=1, help="independent adaptation runs (paper: 3)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--budget", type=positive_int, default=16, help="candidates per restart, initial included")
    ap.add_argument("--width", type=positive_int, default=2, help="W: active leaves")
    ap.add_argument("--depth", type=positive_int, default=4, help="D: lineage depth")
    ap.add_argument("--repeats", type=positive_int, default=3, help="adaptation repeats per instance")
    ap.add_argument("--test-repeats", type=positive_int, default=3, help="held-out repeats for the selected harness")
    ap.add_argument("--report-test-repeats", type=int, default=1,
                    help="held-out repeats for every other candidate (the report's SR-per-candidate plot)")
    ap.add_argument("--agents", choices=("offline", "offline-catalogue", "random", "hill", "llm"), default="offline",
                    help="offline: ranked search of the edit space generated from the harness; offline-catalogue: "
                         "the hand-written catalogue; random, hill: baselines over the same space")
    ap.add_argument("--base-url", default="")
    ap.add_argument("--model", default="")
    ap.add_argument("--api-key-env", default="OPENAI_API_KEY")
    ap.add_argument("--max-tokens-total", type=int, default=2_000_000, help="spend cap for --agents llm")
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
    add_cache_option(ap)
    add_processes_option(ap)
    add_evidence_frames_option(ap)
    return ap


def _configs(args):
    from adahvla_jax.config import EnvConfig, EvalConfig, ExecutorConfig, HarnessConfig, RolloutConfig
    from adapt.loop import AdaptConfig
    from envs_mjx.physics import default_backend
    acfg = AdaptConfig(budget=args.budget, width=args.width, depth=args.depth, repeats=args.repeats,
                       graph=not args.no_graph, select=args.select, shared_context=args.shared_context,
                       single_agent=args.single_agent, merge_evidence_hypotheses=args.merge_evidence_hypotheses)
    ecfg = EvalConfig(env=EnvConfig(suite=args.suite, body=args.body, backend=args.backend or default_backend()),
                      executor=ExecutorConfig(name=args.executor), harness=HarnessConfig(
                          reasoner=args.reasoner, reasoner_error=args.reasoner_error, reasoner_skill=args.reasoner_skill,
                          base_url=args.base_url, model=args.model),
                      rollout=RolloutConfig(seed=args.seed, local_processes=args.local_processes,
                                            evidence_frames=args.evidence_frames))
    return acfg, ecfg


def check_suite_version(out: Path, version: str) -> None:
    """A run folder's adaptation results name the suite version they were scored on; going on with
    another version would score later candidates on another adaptation split."""
    for f in sorted(out.glob("restart_*/adapt/c*/results.json"))[:1]:
        made = json.loads(f.read_text()).get("suite")
        if made != version:
            raise ValueError(f"{out} was adapted on suite {made!r}, this checkout has {version!r} (another "
                             f"adaptation split); resume it on a checkout of {made!r}, or start a new run folder")


def run(args) -> dict:
    from adahvla_jax.config import to_json
    from adahvla_jax.evaluate import build_run, make_reasoner
    from adapt.loop import Restart, run_restarts
    from adapt.memory import AdaptationMemory
    from adapt.report import write_report
    from adapt.timing import PhaseTimer
    from harness.llm import summarize_calls
    timer = PhaseTimer()
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    acfg, ecfg = _configs(args)
    atomic_write(out / "config.json", json.dumps({"args": {k: str(v) if isinstance(v, Path) else v
                                                          for k, v in vars(args).items()},
                                                 "adapt": asdict(acfg), "eval": to_json(ecfg)}, indent=1))
    shared = AdaptationMemory(args.memory) if args.memory else None
    with timer.phase("start-up (world, suite, executor)"):
        base = build_run(ecfg)  # resolves the world, suite, executor: bad input fails here, before any rollout
    check_suite_version(out, base.suite["version"])
    initial = base.harness(args.harness)
    restarts = []
    for k in range(args.restarts):
        seed = args.seed + k
        rcfg = replace(ecfg, rollout=replace(ecfg.rollout, seed=seed))
        rdir = out / f"restart_{k}"
        agents = _agents(args, acfg, make_reasoner(rcfg, base.world, seed=seed), rdir / "calls.jsonl", seed)
        print(f"restart {k} (seed {seed}): {rdir}", flush=True)
        restarts.append(Restart(rdir, acfg, rcfg, initial, agents, shared or AdaptationMemory(rdir / "memory"),
                                log=(lambda msg, k=k: print(f"[r{k}] {msg.strip()}" if args.restarts > 1 else msg,
                                                            flush=True)), timer=timer))
    bests = run_restarts(restarts, lambda msg: print(msg, flush=True))
    with timer.phase("test rollouts (held-out split)"):
        _score_test(restarts, bests, args, base)
    selected = []
    for k, (restart, best) in enumerate(zip(restarts, bests)):
        rdir = restart.rdir
        res = json.loads((rdir / "test" / f"c{best['index']:02d}" / "results.json").read_text())
        doc = {"restart": k, "seed": args.seed + k, "candidate": best["index"], "source": str(restart.source_path(best)),
               "revision_chain": [n["revision"] for n in reversed(restart.graph.lineage(best)) if n["revision"]],
               "adapt_success_rate": best["adapt"]["success_rate"], "success_rate": res["success_rate"],
               "success_rate_sd": res["success_rate_sd"], "test": {k2: res[k2] for k2 in (
                   *res["metrics"][1:], "n_rollouts", "n_failed")},
               "wall_seconds": round(timer.to_json()["wall_s"], 1), "agent_calls": summarize_calls(rdir / "calls.jsonl")}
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
            _baseline_paths(out, base, selected[0])
        timer.save(out / "timings.json")
        write_report(out)
    timer.save(out / "timings.json")
    return top


def _score_test(restarts, bests, args, base) -> None:
    """The held-out test, after selection and outside everything the agents see, in ONE batch: each
    restart's selected harness (--test-repeats) and every other evaluated candidate (the report's
    SR per candidate, --report-test-repeats). All with the evaluation's own seed and reasoner (as
    the Single VLA and Initial Harness are tested), so the restarts' figures differ only by the
    harness each selected; a source shared by several candidates is rolled out once."""
    from adahvla_jax.evaluate import build_run
    wanted = []  # (folder, source path, repeats)
    for r, best in zip(restarts, bests):
        wanted.append((r.rdir / "test" / f"c{best['index']:02d}", r.source_path(best), args.test_repeats))
        if args.report_test_repeats > 0:
            wanted += [(r.rdir / "test" / f"all_c{n['index']:02d}", r.source_path(n), args.report_test_repeats)
                       for n in r.graph.evaluated()]
    todo = {}  # digest -> [(folder, source, repeats)]: one rollout set per source, at its most repeats
    for folder, src, reps in wanted:
        if not (folder / "results.json").exists():
            todo.setdefault(_digest_of(src), []).append((folder, src, reps))
    for group in todo.values():
        group.sort(key=lambda x: -x[2])
    names = {f"t{i:02d}": d for i, d in enumerate(todo)}
    cfg = replace(base.config, split="test", rollout=replace(base.config.rollout, seed=args.seed))
    run = build_run(cfg)
    cands = {n: todo[d][0][1] for n, d in names.items()}
    outs = {n: todo[d][0][0] for n, d in names.items()}
    repeats = {n: todo[d][0][2] for n, d in names.items()}
    reasoners = {}
    for name, (src, reasoner) in _baselines(args, base, restarts[0]).items():  # in the same batch
        folder = args.out / "baselines" / f"test_{name}"
        if not (folder / "results.json").exists():
            cands[name], outs[name], repeats[name] = src, folder, args.report_test_repeats
            if reasoner is not None:
                reasoners[name] = reasoner
    if cands:
        run.score(cands, outs, label=f"test split: {len(cands)} distinct candidates and baselines",
                  repeats=repeats, reasoners=reasoners)
    for group in todo.values():
        (first, _, most), rest = group[0], group[1:]
        for folder, _, reps in rest:  # the same source and seeds: the same rollouts, repeat for repeat
            _subset(first, folder, reps, most)


def _baselines(args, base, first) -> dict:
    """The report's reference rows on the test split: the Single VLA and the oracle ceiling (the
    Initial Harness with the privileged reasoner made error-free), at --report-test-repeats."""
    if args.report_test_repeats <= 0:
        return {}
    from adahvla_jax.evaluate import make_reasoner
    from adahvla_jax.worlds import ORACLE
    out = {"single-vla": (base.harness("single-vla"), None)}
    if ORACLE in base.world.reasoners:
        cfg = replace(base.config, harness=replace(base.config.harness, reasoner=ORACLE, reasoner_error=0.0))
        out["oracle"] = (first.source_path(first.graph.nodes[0]), make_reasoner(cfg, base.world, seed=args.seed))
    return out


def _reference(out: Path, restarts, bests) -> dict:
    """Single VLA, Initial, Adapted (its instances' success pooled over restarts) and the oracle
    ceiling on the test split: each SR with its 95 % bootstrap interval over the test instances,
    and the paired differences (adahvla_jax.stats)."""
    from adahvla_jax.stats import bootstrap_sr, paired_bootstrap, per_instance, pooled

    def load(folder: Path):
        f = folder / "results.json"
        return per_instance(json.loads(f.read_text())["per_instance"]) if f.exists() else None
    adapted = [load(r.rdir / "test" / f"c{b['index']:02d}") for r, b in zip(restarts, bests)]
    rows = {"Single VLA": load(out / "baselines" / "test_single-vla"),
            "Initial": load(restarts[0].rdir / "test" / "all_c00") or load(restarts[0].rdir / "test" / "c00"),
            "Adapted": pooled(adapted),
            "oracle ceiling": load(out / "baselines" / "test_oracle")}
    rows = {k: v for k, v in rows.items() if v}
    srs = {k: {"success_rate": b["diff"], "low": b["low"], "high": b["high"], "n": b["n"]}
           for k, b in ((k, bootstrap_sr(v)) for k, v in rows.items())}
    pairs = (("Single VLA", "Initial"), ("Initial", "Adapted"), ("Single VLA", "Adapted"), ("Adapted", "oracle ceiling"))
    return {"success_rate": srs, "differences": {f"{b} - {a}": paired_bootstrap(rows[a], rows[b])
                                                 for a, b in pairs if a in rows and b in rows}}


def _subset(src: Path, dst: Path, repeats: int, most: int) -> None:
    """dst's results: the first ``repeats`` repeats of src's rollouts (and their evidence)."""
    import re
    import shutil

    from adahvla_jax.engine import Outcome
    from adahvla_jax.summary import summarize
    from adahvla_jax.worlds import get_world
    shutil.rmtree(dst, ignore_errors=True)
    (dst / "evidence").mkdir(parents=True)
    res = json.loads((src / "results.json").read_text())
    if repeats < most:
        outcomes = [Outcome(**o) for o in res["per_instance"] if o["repeat"] < repeats]
        res = {**res, **summarize(outcomes, repeats, get_world(res["world"]).metric_keys())}
        res["config"]["rollout"]["repeats"] = repeats
    for f in (src / "evidence").glob("*.msgpack"):
        m = re.search(r"_r(\d+)\.msgpack$", f.name)
        if m and int(m.group(1)) < repeats:
            shutil.copy2(f, dst / "evidence" / f.name)
    atomic_write(dst / "results.json", json.dumps(res, indent=1))


def _digest_of(path: Path) -> str:
    from harness.sandbox import revision_digest
    return revision_digest(Path(path).read_text())


def _baseline_paths(out: Path, base, first: dict) -> None:
    """Single VLA, Initial and the adapted harness on the same test instances, in the world's plot."""
    from adahvla_jax.evaluate import build_run
    from adahvla_jax.worlds import load
    cfg = replace(base.config, split="test", limit=3, rollout=replace(base.config.rollout, repeats=1))
    run = build_run(cfg)
    r0 = out / "restart_0"
    runs = {"Single VLA": out / "baselines" / "single-vla", "Initial": out / "baselines" / "initial",
            "Adapted": out / "baselines" / "adapted"}
    sources = {"Single VLA": run.harness("single-vla"), "Initial": r0 / "candidates" / "c00.py",
               "Adapted": Path(first["source"])}
    todo = {k: v for k, v in sources.items() if not (runs[k] / "results.json").exists()}
    if todo:
        run.score(todo, {k: runs[k] for k in todo}, label="baselines for the paths plot")
    load(base.world.compare_plot)(out, run.suite, run.instance_ids(), runs)


def _agents(args, acfg, reasoner, calls_path=None, seed: int | None = None):
    if args.agents != "llm":
        from adapt.search_agents import offline_agents
        return offline_agents(args.agents, acfg, reasoner, seed=args.seed if seed is None else seed)
    from adapt.llm_agents import LLMAgents
    if not args.base_url or not args.model:
        raise ValueError("--agents llm needs --base-url and --model")
    return LLMAgents(acfg, reasoner, args.base_url, args.model, os.environ.get(args.api_key_env),
                     max_tokens_total=args.max_tokens_total, calls_path=calls_path,
                     timeout_s=args.llm_timeout, retries=args.llm_retries, max_tokens=args.llm_max_tokens)


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.resume:
        cfg_file = args.resume / "config.json"
        if not cfg_file.exists():
            print(f"error: {args.resume} holds no config.json; nothing to resume", file=sys.stderr)
            return 2
        saved = json.loads(cfg_file.read_text())["args"]
        saved.update(out=str(args.resume), resume=None)
        saved.setdefault("reasoner", "oracle")  # a run from before --reasoner had the oracle (then: grounded)
        args = ap.parse_args([])
        for k, v in saved.items():
            setattr(args, k, Path(v) if k in ("out", "memory") and v not in (None, "None") else
                    (None if v == "None" else v))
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
    from adahvla_jax.cli import check_out, register_worlds
    try:
        register_worlds(args.world)
        check_out(args.out)
        top = run(args)
    except (ValueError, FileNotFoundError, ImportError, AttributeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"adapted test SR {top['success_rate']:.3f} ± {top['success_rate_sd']:.3f} over "
          f"{len(top['restarts'])} restart(s); report: {args.out / 'report.html'}")
    return 0
