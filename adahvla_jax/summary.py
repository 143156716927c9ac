"""Aggregate rollout outcomes into the numbers a paper table reports (mean and SD over repeats)."""

from __future__ import annotations

from collections import Counter, defaultdict

import numpy as np

# Per world: the metrics averaged after success; (column title, key, shown as percent).
METRICS = ("success", "spl", "navigation_error", "oracle_success", "path_length")
ARM_METRICS = ("success", "goal_condition", "stage_fraction", "declared_complete", "path_length")
COLUMNS = {METRICS: (("SR (%)", "success_rate", True), ("SPL (%)", "spl", True), ("NE (m)", "navigation_error", False),
                     ("OSR (%)", "oracle_success", True), ("PL (m)", "path_length", False)),
           ARM_METRICS: (("SR (%)", "success_rate", True), ("GC (%)", "goal_condition", True),
                         ("stages (%)", "stage_fraction", True), ("declared (%)", "declared_complete", True),
                         ("EE path (m)", "path_length", False))}


def metric_set(outcomes) -> tuple:
    """The metric set of these outcomes' world (navigation unless a rollout reports stages)."""
    return ARM_METRICS if any("stage_fraction" in o.metrics for o in outcomes) else METRICS


def _mean_sd(values) -> tuple[float, float]:
    v = np.asarray(values, float)
    if len(v) == 0:
        return float("nan"), float("nan")
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0


def summarize(outcomes, repeats: int) -> dict:
    """Success rate counts a failed rollout (harness error, NaN physics) as unsuccessful, and the
    failures are reported with their reasons; the other metrics average the rollouts that ran."""
    metrics = metric_set(outcomes)
    per_repeat = defaultdict(list)
    for o in outcomes:
        per_repeat[o.repeat].append(o)
    rows = []
    for r in sorted(per_repeat):
        os_ = per_repeat[r]
        ran = [o for o in os_ if o.metrics]
        row = {"repeat": r, "n": len(os_), "failed": sum(o.status == "failed" for o in os_),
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
    out.update({"repeats": repeats, "n_rollouts": len(outcomes),
                "n_failed": int(sum(o.status == "failed" for o in outcomes)),
                "failure_reasons": dict(reasons), "per_repeat": rows,
                "reasoner_unavailable": int(sum(unavailable)),
                "per_instance": [o.to_json() for o in outcomes]})
    return out


def print_table(results: dict) -> None:
    def f(m, pct=False):
        k = 100.0 if pct else 1.0
        return f"{results[m] * k:6.1f} ± {results[m + '_sd'] * k:4.1f}"
    print(f"\n{results.get('harness', '')} on {results.get('suite', '')} / {results.get('split', '')}: "
          f"{results['n_rollouts']} rollouts, {results['repeats']} repeats, "
          f"{results['n_failed']} failed, {results.get('wall_seconds', 0):.0f} s")
    cols = COLUMNS[tuple(results.get("metrics", METRICS))]
    print("  " + "".join(f"{title:<16}" for title, _, _ in cols))
    print("  " + "".join(f"{f(key, pct):<16}" for _, key, pct in cols))
    if results["failure_reasons"]:
        print(f"  failures: {results['failure_reasons']}")
