"""Evaluate a harness on a suite split, all instances x repeats in one batch.

    python -m adahvla_jax.evaluate --suite navila-lh --split test --harness initial --repeats 3 --out runs/initial
    python -m adahvla_jax.evaluate --suite navila-lh --split adapt --harness path/to/my_harness.py --backend mjx

Writes <out>/results.json (success_rate mean over repeats and its SD, SPL, navigation error, oracle
success, per-repeat and per-instance outcomes, the resolved config), <out>/evidence/ (one msgpack
per rollout, aligned by request id R_i) and <out>/trajectories.png.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path


@dataclass(frozen=True)
class HarnessConfig:
    harness: str = "initial"
    ablate: tuple = ()  # runtime ablations: task_plan, buffer_reset, recover, completion; compact_context
    reasoner: str = "grounded"
    reasoner_error: float = 0.2
    base_url: str = ""
    model: str = ""
    reasoner_timeout: float = 60.0  # seconds per HTTP attempt (--reasoner openai)
    reasoner_retries: int = 2  # further attempts after a failed one


@dataclass(frozen=True)
class ExecutorConfig:
    name: str = ""  # "" = the suite's default (adahvla_jax.registry.default_executor)
    noise: float = 0.04


@dataclass(frozen=True)
class EvalConfig:
    env: object
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)
    harness: HarnessConfig = field(default_factory=HarnessConfig)
    rollout: object = None
    split: str = "test"
    limit: int = 0
    process: int = 0  # multi-host: this process takes items[process::processes]
    processes: int = 1


ABLATIONS = ("task_plan", "buffer_reset", "recover", "completion", "compact_context")


def harness_options(ablate) -> dict:
    opts = {}
    for a in ablate:
        a = a.replace("-", "_").removeprefix("no_")
        if a not in ABLATIONS:
            raise ValueError(f"unknown ablation {a!r}; known: {', '.join(ABLATIONS)}")
        opts[a] = a == "compact_context"  # compact context is switched on, the others off
    return opts


def make_reasoner(cfg: HarnessConfig, seed: int, api_key: str | None, suite: str = "navila-lh"):
    if cfg.reasoner == "grounded":
        from adahvla_jax.registry import is_arm_suite
        if is_arm_suite(suite):
            from harness.reasoners.grounded_arm import GroundedArmReasoner
            return GroundedArmReasoner(error_rate=cfg.reasoner_error, seed=seed)
        from harness.reasoners.grounded import GroundedReasoner
        return GroundedReasoner(error_rate=cfg.reasoner_error, seed=seed)
    if cfg.reasoner == "openai":
        if not cfg.base_url or not cfg.model:
            raise ValueError("--reasoner openai needs --base-url and --model")
        from adahvla_jax.registry import is_arm_suite
        from harness.reasoners.openai_compat import OpenAIReasoner
        return OpenAIReasoner(cfg.base_url, cfg.model, api_key=api_key, timeout_s=cfg.reasoner_timeout,
                              retries=cfg.reasoner_retries, world="tabletop" if is_arm_suite(suite) else "navigation")
    raise ValueError(f"unknown reasoner {cfg.reasoner!r}; known: grounded, openai")


def evaluate(cfg: EvalConfig, out: Path | None, api_key: str | None = None, show_progress: bool = True) -> dict:
    """Evaluate cfg.harness.harness on cfg.split; writes results.json, evidence/ and a plot to out."""
    from adahvla_jax import registry
    path = registry.resolve_harness(cfg.harness.harness, cfg.env.suite)
    results = evaluate_candidates(cfg, {cfg.harness.harness: path}, {cfg.harness.harness: out},
                                  api_key=api_key, show_progress=show_progress)[cfg.harness.harness]
    if out and cfg.process == 0 and not registry.is_arm_suite(cfg.env.suite):
        try:
            from adahvla_jax.plots import plot_trajectories
            suite = registry.load_suite(cfg.env.suite)
            ids = [o["instance_id"] for o in results["per_instance"] if o["repeat"] == 0]
            plot_trajectories(out, suite, ids[:6])
        except Exception as e:  # noqa: BLE001 - a plot must never lose the results
            print(f"warning: trajectories plot failed: {e}", file=sys.stderr)
    return results


def evaluate_candidates(cfg: EvalConfig, candidates: dict, outs: dict, api_key: str | None = None,
                        show_progress: bool = True, reasoner=None) -> dict:
    """Score several harness revisions ({name: path}) on cfg.split in ONE batch; each gets its
    own results (and, where outs[name] is set, results.json + evidence/ there)."""
    from tqdm import tqdm

    from adahvla_jax import registry
    from adahvla_jax.engine import Item, run_batch
    from adahvla_jax.evidence import EvidenceLog
    from adahvla_jax.summary import summarize
    from harness.sandbox import revision_digest

    suite = registry.load_suite(cfg.env.suite)
    if cfg.split not in suite["splits"]:
        raise ValueError(f"unknown split {cfg.split!r}; known: {', '.join(suite['splits'])}")
    by_id = {i["id"]: i for i in suite["instances"]}
    ids = suite["splits"][cfg.split][: cfg.limit or None]
    options = harness_options(cfg.harness.ablate)
    items, revisions, names, digests = [], {}, [], {}
    for name, path in candidates.items():
        digest = revision_digest(Path(path).read_text())
        revisions[digest], digests[name] = str(path), digest
        for r in range(cfg.rollout.repeats):
            for iid in ids:
                items.append(Item(f"{name}/{digest[:12]}/{iid}/r{r}", digest, by_id[iid], r, options))
                names.append(name)
    if cfg.processes > 1:  # multi-host: each process runs its share on its own local devices
        items, names = items[cfg.process::cfg.processes], names[cfg.process::cfg.processes]
    executor = registry.make_executor(executor_name(cfg), **_executor_kwargs(cfg))
    reasoner = reasoner or make_reasoner(cfg.harness, cfg.rollout.seed, api_key, cfg.env.suite)
    from harness.llm import attach_call_log
    calls = attach_call_log(reasoner, [outs.get(n) for n in candidates])  # <out>/calls.jsonl, LLM reasoners only
    dirs = [outs.get(n) for n in names]
    evidence = EvidenceLog(dirs, items) if all(dirs) else None
    label = next(iter(candidates)) if len(candidates) == 1 else f"{len(candidates)} candidates"
    bar = tqdm(total=min(cfg.rollout.max_decisions, max_decisions(suite)), unit="boundary", mininterval=2.0,
               desc=f"{label} x {len(items)}", disable=not show_progress, file=sys.stderr)

    def progress(R, n_active):
        bar.update(1)
        bar.set_postfix(active=n_active)
    t0 = time.perf_counter()
    outcomes = run_batch(items, suite, cfg.env, executor, revisions, reasoner, cfg.rollout, evidence, progress)
    bar.close()
    wall = time.perf_counter() - t0
    out = {}
    for name in candidates:
        mine = [o for o, n in zip(outcomes, names) if n == name]
        results = summarize(mine, cfg.rollout.repeats)
        results.update({"suite": suite["version"], "split": cfg.split, "harness": name,
                        "harness_path": str(candidates[name]),
                        "harness_digest": digests[name], "wall_seconds": round(wall, 2),
                        "batch": len(items), "config": jsonable(asdict(cfg))})
        if calls is not None:  # the batch's reasoner calls: every candidate in it shared them
            results["reasoner_calls"] = calls.summary()
        if outs.get(name):
            Path(outs[name]).mkdir(parents=True, exist_ok=True)
            part = "results.json" if cfg.processes == 1 else f"results.p{cfg.process}.json"
            (Path(outs[name]) / part).write_text(json.dumps(results, indent=1))
        out[name] = results
    if cfg.processes > 1:
        out = _merge_processes(cfg, outs, out, suite)
    return out


def _merge_processes(cfg: EvalConfig, outs: dict, out: dict, suite: dict) -> dict:
    """Multi-host: wait for every process, then process 0 merges their per-process results
    (the output folder must be shared between hosts)."""
    from jax.experimental import multihost_utils

    from adahvla_jax.engine import Outcome
    from adahvla_jax.summary import summarize
    multihost_utils.sync_global_devices("adahvla-jax evaluate: results written")
    if cfg.process != 0:
        return out
    for name, folder in outs.items():
        if not folder:
            continue
        parts = [json.loads((Path(folder) / f"results.p{k}.json").read_text()) for k in range(cfg.processes)]
        outcomes = [Outcome(**o) for p in parts for o in p["per_instance"]]
        merged = {**parts[0], **summarize(outcomes, cfg.rollout.repeats), "processes": cfg.processes}
        (Path(folder) / "results.json").write_text(json.dumps(merged, indent=1))
        out[name] = merged
    return out


def max_decisions(suite: dict) -> int:
    if "max_decisions" in suite:
        return suite["max_decisions"]
    from envs_mjx.panda import constants as C
    return suite["max_steps"] // C.DECISION_STEPS


def executor_name(cfg: EvalConfig) -> str:
    from adahvla_jax.registry import default_executor
    return cfg.executor.name or default_executor(cfg.env.suite)


def _executor_kwargs(cfg: EvalConfig) -> dict:
    """The built-in stand-ins see the world's camera: give them its resolution."""
    name = executor_name(cfg)
    if name == "navila-procedural":
        from executors.navila_procedural import NavilaConfig
        return {"config": NavilaConfig(width=cfg.env.width, height=cfg.env.height, noise=cfg.executor.noise)}
    if name.startswith("arena-procedural-") or name == "arena-tiny-vla":
        from dataclasses import replace
        from executors.arena_procedural import LEVELS
        level = name.removeprefix("arena-procedural-") if name != "arena-tiny-vla" else "high"
        if level in LEVELS:
            return {"config": replace(LEVELS[level], width=cfg.env.width, height=cfg.env.height)}
    return {}


def jsonable(x):
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    return x


def parse_camera(text: str, suite: str) -> tuple[int, int]:
    from adahvla_jax.registry import is_arm_suite
    text = text or ("64x48" if is_arm_suite(suite) else "40x30")
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise SystemExit(f"--camera must look like 40x30, got {text!r}")
    return w, h


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m adahvla_jax.evaluate", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", default="navila-lh", help="suite name (default: navila-lh)")
    ap.add_argument("--split", default="test", help="adapt (10 instances) or test (40)")
    ap.add_argument("--harness", default="initial",
                    help="initial, single-vla, or a path to a harness revision .py file")
    ap.add_argument("--ablate", default="", help="comma list of runtime ablations: no-task-plan, "
                    "no-buffer-reset, no-recover, no-completion, compact-context")
    ap.add_argument("--repeats", type=int, default=3, help="repeats per instance (different seeds)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--body", choices=("base", "go2"), default="base",
                    help="base: trunk on planar joints (fast); go2: legged Menagerie Go2")
    ap.add_argument("--locomotion", default="",
                    help="go2 body: go2-ppo (default, the shipped learned policy), go2-stance (stands "
                         "still; throughput only) or a path to a trained policy .msgpack")
    ap.add_argument("--backend", choices=("mjx", "mujoco"), default=None,
                    help="physics engine (default: mjx on an accelerator, mujoco on a CPU)")
    ap.add_argument("--executor", default="", help="registered executor name or module:attr (default: "
                    "navila-procedural for navila-lh, arena-procedural-high for arena-lh-*)")
    ap.add_argument("--reasoner", choices=("grounded", "openai"), default="grounded")
    ap.add_argument("--reasoner-error", type=float, default=0.2,
                    help="error rate of the offline grounded reasoner")
    ap.add_argument("--base-url", default="", help="OpenAI-compatible endpoint (with --reasoner openai)")
    ap.add_argument("--model", default="", help="model name at --base-url")
    ap.add_argument("--api-key-env", default="OPENAI_API_KEY", help="environment variable holding the key")
    ap.add_argument("--reasoner-timeout", type=float, default=60.0, help="seconds per reasoner HTTP attempt")
    ap.add_argument("--reasoner-retries", type=int, default=2, help="further attempts after a failed one "
                    "(none after HTTP 400/401/403/404)")
    ap.add_argument("--limit", type=int, default=0, help="only the first N instances of the split")
    ap.add_argument("--max-decisions", type=int, default=128, help="cap on decisions per episode")
    ap.add_argument("--camera", default="", help="camera resolution WxH (default: 40x30 navigation, "
                    "64x48 table top)")
    ap.add_argument("--decision-timeout", type=float, default=10.0, help="harness seconds per decision")
    ap.add_argument("--out", type=Path, default=None, help="output folder (results.json, evidence/)")
    ap.add_argument("--coordinator", default=None, help="multi-host: coordinator address host:port")
    ap.add_argument("--num-processes", type=int, default=None, help="multi-host: number of processes")
    ap.add_argument("--process-id", type=int, default=None, help="multi-host: this process's index")
    ap.add_argument("--no-progress", action="store_true")
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from envs_mjx.jax_setup import prepare_jax
    prepare_jax()
    from adahvla_jax.sharding import initialize_distributed
    process, processes = initialize_distributed(args.coordinator, args.num_processes, args.process_id)
    from adahvla_jax.summary import print_table
    from adahvla_jax.engine import RolloutConfig
    from envs_mjx.go2.nav_env import EnvConfig
    from envs_mjx.physics import default_backend
    w, h = parse_camera(args.camera, args.suite)
    cfg = EvalConfig(
        env=EnvConfig(suite=args.suite, body=args.body, backend=args.backend or default_backend(),
                      width=w, height=h, locomotion=args.locomotion),
        executor=ExecutorConfig(name=args.executor),
        harness=HarnessConfig(harness=args.harness, ablate=tuple(a for a in args.ablate.split(",") if a),
                              reasoner=args.reasoner, reasoner_error=args.reasoner_error,
                              base_url=args.base_url, model=args.model, reasoner_timeout=args.reasoner_timeout,
                              reasoner_retries=args.reasoner_retries),
        rollout=RolloutConfig(repeats=args.repeats, seed=args.seed, decision_timeout_s=args.decision_timeout,
                              max_decisions=args.max_decisions),
        split=args.split, limit=args.limit, process=process, processes=processes)
    try:
        results = evaluate(cfg, args.out, api_key=os.environ.get(args.api_key_env),
                           show_progress=not args.no_progress)
    except (ValueError, FileNotFoundError, ImportError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print_table(results)
    if args.out:
        print(f"results: {args.out / 'results.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
