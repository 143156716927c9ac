"""Intervals for the reported success rates (numpy only).

- ``paired_bootstrap``: the difference of two harnesses' success on the same test instances,
  each instance's success averaged over its repeats, instances resampled with replacement (the
  same resample for both harnesses: the pairing), 10 000 resamples with a fixed seed, the
  percentile 95 % interval.
- ``bootstrap_sr``: one SR and its interval by the same bootstrap, so every column has the same
  kind of interval; ``wilson``: the Wilson score interval of one SR over n rollouts.
- ``python -m adapt.stats A B ...`` prints those figures from results.json files; every
  results.json carries its own SR interval (``success_rate_ci``, adahvla_jax.summary).
"""

from __future__ import annotations

import numpy as np

RESAMPLES = 10_000
SEED = 0


def per_instance(outcomes) -> dict:
    """instance -> success averaged over repeats, from results.json's per_instance list or
    (instance, success) pairs. A failed rollout counts as no success, as success_rate counts it
    (adahvla_jax.summary); its reason stays in the results."""
    acc = {}
    for o in outcomes:
        inst, s = (o["instance_id"], o.get("metrics", {}).get("success")) if isinstance(o, dict) else o
        acc.setdefault(inst, []).append(float(bool(s)))
    return {k: float(np.mean(v)) for k, v in acc.items()}


def pooled(rows: list[dict]) -> dict:
    """instance -> success averaged over several runs of the same instances (restarts' harnesses)."""
    if any(r.keys() != rows[0].keys() for r in rows):
        raise ValueError("the pooled runs are not over the same instances")
    return {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}


def paired_bootstrap(a: dict, b: dict, resamples: int = RESAMPLES, seed: int = SEED, level: float = 0.95) -> dict:
    """SR(b) - SR(a) over the instances both scored: the mean difference and its interval."""
    common = sorted(set(a) & set(b))
    if not common:
        raise ValueError("paired_bootstrap: the two harnesses share no scored test instance; score both on "
                         "the same split")
    d = np.array([b[k] - a[k] for k in common])
    idx = np.random.default_rng(seed).integers(len(d), size=(resamples, len(d)))
    means = d[idx].mean(axis=1)
    lo, hi = np.quantile(means, [(1 - level) / 2, 1 - (1 - level) / 2])
    return {"diff": float(d.mean()), "low": float(lo), "high": float(hi), "n": len(d),
            "excludes_zero": bool(lo > 0 or hi < 0)}


def wilson(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """The Wilson score interval of successes/n (95 % by default)."""
    if n <= 0:
        raise ValueError(f"wilson: n must be positive, got {n}")
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


def bootstrap_sr(a: dict, **kw) -> dict:
    """One harness's SR and its interval, by the same instance bootstrap as the differences."""
    return paired_bootstrap({k: 0.0 for k in a}, a, **kw)
