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
import time
from dataclasses import asdict, replace
from pathlib import Path

from adahvla_jax.cli import positive_int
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
    ap.add_argument("--memory", type=Path, default=None, help="adaptation memory folder shared across runs")
    ap.add_argument("--harness", default="initial", help="candidate 0")
    ap.add_argument("--executor", default="", help="registered executor name or module:attr (default: the "
                    "suite's: navila-procedural, arena-procedural-high)")
    ap.add_argument("--body", choices=("base", "go2"), default="base")
    ap.add_argument("--backend", choices=("mjx", "mujoco"), default=None)
    ap.add_argument("--reasoner-error", type=float, default=0.2)
    ap.add_argument("--no-graph", action="store_true", help="ablation: flat history")
    ap.add_argument("--select", choices=("priority", "sr"), default="priority",
                    help="ablation sr: choose by adaptation SR alone")
    ap.add_argument("--shared-context", action="store_true", help="ablation: one context for all roles")
    ap.add_argument("--single-agent", action="store_true", help="ablation: one agent does every role")
    ap.add_argument("--merge-evidence-hypotheses", action="store_true",
                    help="ablation: observations and explanations in one list")
    return ap


def _configs(args):
    from adahvla_jax.config import EnvConfig, EvalConfig, ExecutorConfig, HarnessConfig, RolloutConfig
    from adapt.loop import AdaptConfig
    from envs_mjx.physics import default_backend
    acfg = AdaptConfig(budget=args.budget, width=args.width, depth=args.depth, repeats=args.repeats,
                       graph=not args.no_graph, select=args.select, shared_context=args.shared_context,
                       single_agent=args.single_agent, merge_evidence_hypotheses=args.merge_evidence_hypotheses)
    ecfg = EvalConfig(env=EnvConfig(suite=args.suite, body=args.body, backend=args.backend or default_backend()),
                      executor=ExecutorConfig(name=args.executor), harness=HarnessConfig(reasoner_error=args.reasoner_error),
                      rollout=RolloutConfig(seed=args.seed))
    return acfg, ecfg


def run(args) -> dict:
    from adahvla_jax.config import to_json
    from adahvla_jax.evaluate import build_run, make_reasoner
    from adapt.loop import Restart
    from adapt.memory import AdaptationMemory
    from adapt.report import write_report
    from harness.llm import summarize_calls
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    acfg, ecfg = _configs(args)
    atomic_write(out / "config.json", json.dumps({"args": {k: str(v) if isinstance(v, Path) else v
                                                          for k, v in vars(args).items()},
                                                 "adapt": asdict(acfg), "eval": to_json(ecfg)}, indent=1))
    memory = AdaptationMemory(args.memory or out / "memory")
    base = build_run(ecfg)  # resolves the world, suite, executor: bad input fails here, before any rollout
    initial = base.harness(args.harness)
    selected = []
    for k in range(args.restarts):
        seed = args.seed + k
        rcfg = replace(ecfg, rollout=replace(ecfg.rollout, seed=seed))
        reasoner = make_reasoner(rcfg, base.world, seed=seed)
        rdir = out / f"restart_{k}"
        agents = _agents(args, acfg, reasoner, rdir / "calls.jsonl")
        print(f"restart {k} (seed {seed}): {rdir}", flush=True)
        t0 = time.perf_counter()
        restart = Restart(rdir, acfg, rcfg, initial, agents, memory)
        best = restart.run()
        # held-out test, after selection and outside everything the agents see; with the
        # evaluation's own seed (as the Single VLA and Initial Harness are tested), so that the
        # restarts' test figures differ only by the harness each selected, on the same rollouts
        test_cfg = replace(rcfg, split="test", rollout=replace(rcfg.rollout, repeats=args.test_repeats,
                                                               seed=args.seed))
        sel_dir = rdir / "test" / f"c{best['index']:02d}"
        if not (sel_dir / "results.json").exists():
            build_run(test_cfg).score({"selected": restart.source_path(best)}, {"selected": sel_dir},
                                      label=f"test: selected c{best['index']:02d}")
        res = json.loads((sel_dir / "results.json").read_text())
        others = [n for n in restart.graph.evaluated() if not (rdir / "test" / f"all_c{n['index']:02d}" / "results.json").exists()]
        if others and args.report_test_repeats > 0:
            cfg = replace(rcfg, split="test", rollout=replace(rcfg.rollout, repeats=args.report_test_repeats,
                                                              seed=args.seed))
            build_run(cfg).score({f"c{n['index']:02d}": restart.source_path(n) for n in others},
                                 {f"c{n['index']:02d}": rdir / "test" / f"all_c{n['index']:02d}" for n in others},
                                 label=f"test: {len(others)} candidates for the report")
        doc = {"restart": k, "seed": seed, "candidate": best["index"], "source": str(restart.source_path(best)),
               "revision_chain": [n["revision"] for n in reversed(restart.graph.lineage(best)) if n["revision"]],
               "adapt_success_rate": best["adapt"]["success_rate"], "success_rate": res["success_rate"],
               "success_rate_sd": res["success_rate_sd"], "test": {k2: res[k2] for k2 in (
                   *res.get("metrics", ["success", "spl", "navigation_error", "oracle_success", "path_length"])[1:],
                   "n_rollouts", "n_failed")},
               "wall_seconds": round(time.perf_counter() - t0, 1), "agent_calls": summarize_calls(rdir / "calls.jsonl")}
        atomic_write(rdir / "selected.json", json.dumps(doc, indent=1))
        print(f"  selected c{best['index']:02d} {doc['revision_chain']}: test SR {res['success_rate']:.3f}", flush=True)
        selected.append(doc)
    import numpy as np
    srs = [d["success_rate"] for d in selected]
    top = {"success_rate": float(np.mean(srs)), "success_rate_sd": float(np.std(srs, ddof=1)) if len(srs) > 1 else 0.0,
           "restarts": selected, "split": "test", "suite": args.suite}
    atomic_write(out / "selected.json", json.dumps(top, indent=1))
    if base.world.compare_plot:
        _baseline_paths(out, base, selected[0])
    write_report(out)
    return top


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


def _agents(args, acfg, reasoner, calls_path=None):
    if args.agents != "llm":
        from adapt.search_agents import offline_agents
        return offline_agents(args.agents, acfg, reasoner, seed=getattr(reasoner, "seed", args.seed))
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
        args = ap.parse_args([])
        for k, v in saved.items():
            setattr(args, k, Path(v) if k in ("out", "memory") and v not in (None, "None") else
                    (None if v == "None" else v))
    from envs_mjx.jax_setup import prepare_jax
    prepare_jax()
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
