"""Scoring throughput: where an evaluation's wall time goes, on the real path (``Run.score``).

    python -m bench.scoring                       # all three parts, navila-lh, the C engine
    python -m bench.scoring --parts evaluate      # only the 120-rollout evaluate

- ``evaluate``: the Initial Harness on the test split, 40 instances x 3 draws (what a user's
  ``python -m adahvla_jax.evaluate`` does): wall time, and each part of the loop (results.json
  ``timing``: segments = physics + executor + sensors; harness workers and reasoner; frames;
  evidence; build; the rest) as a share of it. Target: segments >= 60 % of the wall time.
- ``profile``: B = 64, 256, 1024 rollouts (the adaptation pool's instances, more draws where it is
  smaller), at most ``--profile-decisions`` boundaries each: the same parts per boundary and per
  instance-boundary.
- ``scale``: the same harness on 24, 96 and 240 instances x 1 seed, whole episodes: wall time per
  rollout must fall or stay flat as the batch grows. Target: 240 in <= 45 s.

Every part is warm: the evaluate part's batch, cut to 4 boundaries, first compiles in the calling
process and in every local process (each compiles its own programs in its first share). The
persistent compilation cache is off, so the figures do not depend on an earlier run. The local
processes start while the run builds, as in the command lines. Writes ``bench/results/scoring_<device>_<backend>.json``
and a PNG beside it.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

PARTS = ("evaluate", "profile", "scale")


def _score(run, path, ids, seeds, repeats, max_decisions, out=None) -> dict:
    from dataclasses import replace
    run.config = replace(run.config, rollout=replace(run.config.rollout, seed=seeds[0], seeds=tuple(seeds),
                                                     repeats=repeats, max_decisions=max_decisions))
    t = time.perf_counter()
    res = run.score({"h": path}, {"h": out} if out else None, show_progress=False, instances={"h": ids})["h"]
    wall = time.perf_counter() - t
    timing = dict(res["timing"])
    boundaries = max(o["decisions"] for o in res["per_instance"])
    physics = timing.get("segments", 0.0) + timing.get("first segment (compile + run)", 0.0)
    return {"rollouts": res["n_rollouts"], "wall_s": round(wall, 2), "boundaries": boundaries,
            "wall_per_rollout_s": round(wall / res["n_rollouts"], 4), "timing_s": timing,
            "share": {k: round(v / wall, 3) for k, v in timing.items()}, "physics_share": round(physics / wall, 3),
            "per_boundary_ms": {k: round(1000 * v / max(boundaries, 1), 2) for k, v in timing.items()},
            "success_rate": res["success_rate"], "local_processes": res["local_processes"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.scoring", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", default="navila-lh")
    ap.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS))
    ap.add_argument("--profile-batches", type=int, nargs="+", default=[64, 256, 1024])
    ap.add_argument("--profile-decisions", type=int, default=16)
    ap.add_argument("--scale-sizes", type=int, nargs="+", default=[24, 96, 240])
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    args = ap.parse_args(argv)
    from envs_mjx.jax_setup import prepare_jax
    prepare_jax()
    from adahvla_jax.config import EnvConfig, EvalConfig, RolloutConfig
    from adahvla_jax.evaluate import build_run
    from adahvla_jax.provenance import provenance
    from envs_mjx.physics import default_backend
    backend = default_backend()
    run = build_run(EvalConfig(env=EnvConfig(suite=args.suite, backend=backend), split="test",
                               rollout=RolloutConfig(repeats=3)), prestart=True)  # as the command lines do
    path = run.harness("initial")
    test, pool = run.suite["splits"]["test"], run.suite["splits"]["adapt"]
    from bench.common import host_probe
    doc = {"bench": "scoring", "suite": args.suite, "backend": backend, "harness": "initial", **provenance(),
           "probe": {"before": host_probe()}, "parts": {}}  # the host's speed (bench.common.host_probe)
    t = time.perf_counter()
    _score(run, path, test, [0], 3, 4)  # split as the evaluate part is: every local process compiles
    doc["warm_up_s"] = round(time.perf_counter() - t, 2)
    if "evaluate" in args.parts:
        doc["parts"]["evaluate"] = _score(run, path, test, [0], 3, 128)
        print("evaluate:", json.dumps(doc["parts"]["evaluate"]), flush=True)
    if "profile" in args.parts:
        doc["parts"]["profile"] = {}
        for B in args.profile_batches:
            draws = -(-B // len(pool))
            ids = pool[:B] if B <= len(pool) else pool
            r = _score(run, path, ids, list(range(draws)), 1, args.profile_decisions)
            r["per_instance_boundary_us"] = {k: round(1e6 * v / max(r["boundaries"], 1) / r["rollouts"], 1)
                                             for k, v in r["timing_s"].items()}
            doc["parts"]["profile"][str(B)] = r
            print(f"profile B={r['rollouts']}:", json.dumps(r), flush=True)
    if "scale" in args.parts:
        doc["parts"]["scale"] = {}
        for n in args.scale_sizes:
            ids = (pool + test)[:n] if n > len(pool) else pool[:n]
            r = _score(run, path, ids, [0], 1, 128)
            doc["parts"]["scale"][str(n)] = r
            print(f"scale {n}:", json.dumps(r), flush=True)
    doc["probe"]["after"] = host_probe()
    args.out.mkdir(parents=True, exist_ok=True)
    name = f"scoring_{doc['device'].lower().replace(' ', '-')}_{backend}"
    (args.out / f"{name}.json").write_text(json.dumps(doc, indent=1))
    _plot(doc, args.out / f"{name}.png")
    print(f"wrote {args.out / name}.json")
    return 0


def _plot(doc: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    parts = doc["parts"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    rows = [(f"evaluate ({parts['evaluate']['rollouts']})", parts["evaluate"])] if "evaluate" in parts else []
    rows += [(f"B={k}", v) for k, v in parts.get("profile", {}).items()]
    keys = sorted({k for _, r in rows for k in r["timing_s"]})
    left = [0.0] * len(rows)
    for k in keys:
        vals = [r["share"].get(k, 0.0) * 100 for _, r in rows]
        axes[0].barh([n for n, _ in rows], vals, left=left, label=k)
        left = [a + b for a, b in zip(left, vals)]
    axes[0].set_xlabel("% of wall time")
    axes[0].legend(fontsize=6, loc="lower right")
    axes[0].set_title("where the wall time goes", fontsize=9)
    if "scale" in parts:
        ns = [int(k) for k in parts["scale"]]
        axes[1].plot(ns, [parts["scale"][str(n)]["wall_per_rollout_s"] for n in ns], marker="o")
        axes[1].set_xlabel("instances (1 seed)")
        axes[1].set_ylabel("wall seconds per rollout")
        axes[1].set_title("scale", fontsize=9)
        axes[1].grid(alpha=0.3)
    else:
        axes[1].axis("off")
    fig.suptitle(f"{doc['suite']}, {doc['backend']}, {doc['machine']}", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
