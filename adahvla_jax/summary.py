"""Aggregate rollout outcomes into the numbers a paper table reports: the mean over draws (seed,
repeat), its SD over draws, and the 95 % interval over instances and draws (adahvla_jax.stats)."""

from __future__ import annotations

from collections import Counter, defaultdict

import numpy as np

def _mean_sd(values) -> tuple[float, float]:
    v = np.asarray(values, float)
    if len(v) == 0:
        return float("nan"), float("nan")
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0


def summarize(outcomes, repeats: int, metrics: tuple) -> dict:
    """Success rate counts a failed rollout (harness error, NaN physics) as unsuccessful, and the
    failures are reported with their reasons; the other metrics (the world's ``metric_keys()``,
    success first) average the rollouts that ran."""
    per_draw = defaultdict(list)
    for o in outcomes:
        per_draw[(o.seed, o.repeat)].append(o)
    rows = []
    for seed, r in sorted(per_draw):
        os_ = per_draw[(seed, r)]
        ran = [o for o in os_ if o.metrics]
        row = {"seed": seed, "repeat": r, "n": len(os_), "failed": sum(o.status == "failed" for o in os_),
               "success_rate": float(np.mean([bool(o.metrics.get("success")) for o in os_]))}
        for m in metrics[1:]:
            row[m] = float(np.mean([o.metrics[m] for o in ran])) if ran else float("nan")
        rows.append(row)
    out = {"metrics": list(metrics)}
    for m in ("success_rate",) + metrics[1:]:
        mean, sd = _mean_sd([row[m] for row in rows])
        out[m], out[f"{m}_sd"] = mean, sd
    reasons = Counter(o.reason.split(":")[0] for o in outcomes if o.status == "failed")
    # an unsuccessful rollout whose reasoner could not answer says so, whatever else ended it
    unavailable = [getattr(o, "reasoner_unavailable", 0) for o in outcomes]
    reasons.update("reasoner unavailable" for o, n in zip(outcomes, unavailable) if n and not o.metrics.get("success"))
    from adahvla_jax.stats import bootstrap_sr, rows as draw_rows
    ci = bootstrap_sr(draw_rows(outcomes)) if outcomes else None
    out["success_rate_ci"] = [ci["low"], ci["high"]] if ci else None  # 95 %, instances and draws resampled (stats)
    out.update({"repeats": repeats, "seeds": sorted({o.seed for o in outcomes}), "n_rollouts": len(outcomes),
                "n_failed": int(sum(o.status == "failed" for o in outcomes)),
                "failure_reasons": dict(reasons), "per_draw": rows,
                "reasoner_unavailable": int(sum(unavailable)),
                "per_instance": [o.to_json() for o in outcomes]})
    return out


def print_table(results: dict) -> None:
    def f(m, pct=False):
        k = 100.0 if pct else 1.0
        return f"{results[m] * k:6.1f} ± {results[m + '_sd'] * k:4.1f}"
    seeds = results.get("seeds") or [results.get("config", {}).get("rollout", {}).get("seed", 0)]
    print(f"\n{results.get('harness', '')} on {results.get('suite', '')} / {results.get('split', '')}: "
          f"{results['n_rollouts']} rollouts, seeds {','.join(map(str, seeds))} x {results['repeats']} repeats, "
          f"{results['n_failed']} failed, {results.get('wall_seconds', 0):.0f} s")
    from adahvla_jax.worlds import get_world
    cols = get_world(results["world"]).metrics
    print("  " + "".join(f"{title:<16}" for title, _, _ in cols))
    print("  " + "".join(f"{f(key, pct):<16}" for _, key, pct in cols))
    if results.get("success_rate_ci"):
        lo, hi = results["success_rate_ci"]
        print(f"  SR {results['success_rate'] * 100:.1f} % [{lo * 100:.1f}, {hi * 100:.1f}]: 95 % bootstrap interval "
              "over instances and draws (± above: SD over draws)")
    if results["failure_reasons"]:
        print(f"  failures: {results['failure_reasons']}")
    if results.get("timing"):
        parts = sorted(results["timing"].items(), key=lambda kv: -kv[1])
        print("  time: " + ", ".join(f"{k} {v:.1f} s" for k, v in parts if v >= 0.05))
