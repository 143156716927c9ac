"""Intervals for the reported success rates (numpy only), over instances *and* draws.

A rollout is one draw of an instance: its (seed, repeat) pair keys every stochastic source that
is not part of the instance's definition (the reasoner's misjudgements, executor and physics noise;
docs/statistics.md, "What a draw is"). A row is {instance: {draw: success}}.

- ``bootstrap_sr``: one SR and its 95 % interval by a two-stage cluster bootstrap: instances
  resampled with replacement, then each drawn instance's draws resampled with replacement. The
  second stage keeps the draw noise in the interval even when the draws of one instance are few;
  it is slightly conservative (the within-instance variance enters a little more than once), which
  ``tests/adahvla_jax/test_stats.py`` checks by simulated coverage.
- ``paired_difference``: SR(b) - SR(a) on identical (instance, draw) pairs, by the same bootstrap
  applied to the per-draw differences (common random numbers: both harnesses met the same draws).
  Rows scored at other draws are refused with :class:`DrawMismatch`, never silently truncated.
- ``sign_test``: the exact two-sided sign test over the instances whose mean outcome differs
  between two rows (McNemar's exact test at one draw per instance); the race's calls use it, since
  a percentile bootstrap over a handful of discordant instances excludes 0 too readily (5 wins and
  no loss in 72 instances: bootstrap lower bound +1.4 points, exact p = 0.0625).
- ``independent_difference``: the same instances met at *other* draws (two seed sets): instances
  resampled together, each row's draws resampled on their own.
- ``power``: instances x draws needed to detect a difference of D points at 80 % power (and to
  pick the best of K candidates, Bonferroni), from a pilot row or a pilot pair.
"""

from __future__ import annotations

import math

import numpy as np

RESAMPLES = 10_000
SEED = 0
Z95 = 1.959963984540054


class DrawMismatch(ValueError):
    """Two rows compared draw for draw were not scored on the same draws."""


def draw_of(o: dict) -> tuple[int, int]:
    """A results.json per_instance entry's draw; files from before draws were recorded name no seed
    (their seed is the run's, the same for all: 0 stands for it)."""
    return int(o.get("seed") or 0), int(o["repeat"])


def rows(outcomes) -> dict:
    """{instance: {draw: success}} from results.json's per_instance list (or Outcome objects). A
    failed rollout counts as no success, as success_rate counts it (adahvla_jax.summary)."""
    out: dict = {}
    for o in outcomes:
        o = o if isinstance(o, dict) else o.to_json()
        d = out.setdefault(o["instance_id"], {})
        key = draw_of(o)
        if key in d:
            raise ValueError(f"instance {o['instance_id']} has two rollouts at draw (seed, repeat) {key}")
        d[key] = float(bool(o.get("metrics", {}).get("success")))
    return out


def per_instance(row: dict) -> dict:
    """instance -> success averaged over its draws."""
    return {k: float(np.mean(list(v.values()))) for k, v in row.items()}


def pooled(many: list[dict]) -> dict:
    """Several rows of the same instances and draws (restarts' harnesses) as one: each (instance,
    draw)'s success averaged over the rows."""
    first = many[0]
    for r in many[1:]:
        if _draws(r) != _draws(first):
            raise DrawMismatch("the pooled rows were not scored on the same instances and draws")
    return {i: {d: float(np.mean([r[i][d] for r in many])) for d in first[i]} for i in first}


def _draws(row: dict) -> dict:
    return {i: tuple(sorted(v)) for i, v in row.items()}


def _matrix(row: dict, instances: list) -> np.ndarray:
    """[instances, draws] of a row, each instance's draws in a fixed order; every instance must
    have as many draws (a balanced design: the evaluator always scores one)."""
    ks = {len(row[i]) for i in instances}
    if len(ks) != 1:
        raise ValueError(f"instances were scored at different numbers of draws ({sorted(ks)}); score every "
                         "instance at the same seeds and repeats")
    return np.array([[row[i][d] for d in sorted(row[i])] for i in instances], float)


def _two_stage(mats: list[np.ndarray], signs: list[float], resamples: int, seed: int) -> np.ndarray:
    """Bootstrap means of sum(sign * mean(mat)) with the instances resampled jointly (the pairing over
    instances) and each matrix's draws resampled within the drawn instances on their own."""
    rng = np.random.default_rng(seed)
    n = mats[0].shape[0]
    inst = rng.integers(n, size=(resamples, n))
    total = np.zeros(resamples)
    for m, s in zip(mats, signs):
        k = m.shape[1]
        cols = rng.integers(k, size=(resamples, n, k))
        total += s * m[inst[:, :, None], cols].mean(axis=(1, 2))
    return total


def _interval(point: float, boot: np.ndarray, n: int, k: int, level: float) -> dict:
    lo, hi = np.quantile(boot, [(1 - level) / 2, 1 - (1 - level) / 2])
    return {"diff": float(point), "low": float(lo), "high": float(hi), "n": n, "draws": k,
            "excludes_zero": bool(lo > 0 or hi < 0)}


def bootstrap_sr(row: dict, resamples: int = RESAMPLES, seed: int = SEED, level: float = 0.95) -> dict:
    """One row's SR ("diff", kept for one shape of result) and its two-stage interval."""
    inst = sorted(row)
    if not inst:
        raise ValueError("bootstrap_sr: no scored instance")
    m = _matrix(row, inst)
    return _interval(m.mean(), _two_stage([m], [1.0], resamples, seed), len(inst), m.shape[1], level)


def check_same_draws(a: dict, b: dict, what: str = "the two rows") -> list:
    """The instances both rows scored, refusing (one line) rows whose draws differ."""
    common = sorted(set(a) & set(b))
    if not common:
        raise DrawMismatch(f"{what} share no scored instance; score both on the same split")
    for i in common:
        if set(a[i]) != set(b[i]):
            da, db = sorted(a[i]), sorted(b[i])
            raise DrawMismatch(f"{what} were scored at other draws (instance {i}: (seed, repeat) {da} vs {db}); "
                               "a paired difference needs the same seeds and repeats (or compare them as "
                               "independent draws: adapt.stats --independent)")
    return common


def paired_difference(a: dict, b: dict, resamples: int = RESAMPLES, seed: int = SEED, level: float = 0.95,
                      what: str = "the two rows") -> dict:
    """SR(b) - SR(a) over identical (instance, draw) pairs and its interval."""
    common = check_same_draws(a, b, what)
    d = _matrix(b, common) - _matrix(a, common)
    return _interval(d.mean(), _two_stage([d], [1.0], resamples, seed), len(common), d.shape[1], level)


def sign_test(a: dict, b: dict, what: str = "the two rows") -> dict:
    """Instances where b's mean outcome beats a's ("wins"), falls below it ("losses"), and the exact
    two-sided binomial p-value of that split under no difference (1.0 when none differs)."""
    common = check_same_draws(a, b, what)
    d = (_matrix(b, common) - _matrix(a, common)).mean(axis=1)
    wins, losses = int((d > 0).sum()), int((d < 0).sum())
    n, k = wins + losses, min(wins, losses)
    tail = sum(math.comb(n, j) for j in range(k + 1)) / 2 ** n if n else 1.0
    return {"wins": wins, "losses": losses, "p": min(1.0, 2 * tail)}


def independent_difference(a: dict, b: dict, resamples: int = RESAMPLES, seed: int = SEED,
                           level: float = 0.95) -> dict:
    """SR(b) - SR(a) over the instances both scored, at draws that need not match (two seed sets)."""
    common = sorted(set(a) & set(b))
    if not common:
        raise ValueError("the two rows share no scored instance; score both on the same split")
    ma, mb = _matrix(a, common), _matrix(b, common)
    boot = _two_stage([mb, ma], [1.0, -1.0], resamples, seed)
    return _interval(mb.mean() - ma.mean(), boot, len(common), min(ma.shape[1], mb.shape[1]), level)


def wilson(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of successes/n (95 % by default)."""
    if n <= 0:
        raise ValueError(f"wilson: n must be positive, got {n}")
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


def variance_components(a: dict, b: dict | None = None) -> dict:
    """Per-draw variance of a paired difference within an instance (``within``) and the variance of
    instances' true differences (``between``), estimated from a pilot. With two rows on the same
    draws: their per-draw differences. With one row of k >= 2 draws: the difference of two
    independent draw sets of that harness (the noise floor any comparison meets), within = 2 p(1-p)."""
    if b is None:
        inst = sorted(a)
        m = _matrix(a, inst)
        k = m.shape[1]
        if k < 2:
            raise ValueError("a one-row pilot needs at least 2 draws per instance (--seeds or --repeats)")
        within = 2.0 * float(np.mean(m.var(axis=1, ddof=1)))
        return {"within": within, "between": 0.0, "n": len(inst), "draws": k, "pilot": "one row"}
    common = check_same_draws(a, b, "the pilot rows")
    d = _matrix(b, common) - _matrix(a, common)
    k = d.shape[1]
    within = float(np.mean(d.var(axis=1, ddof=1))) if k > 1 else float(d.var(ddof=1))
    between = max(0.0, float(d.mean(axis=1).var(ddof=1)) - (within / k if k > 1 else 0.0))
    return {"within": within, "between": between, "n": len(common), "draws": k, "pilot": "paired rows",
            "observed_diff": float(d.mean())}


def _z(p: float) -> float:
    from statistics import NormalDist
    return NormalDist().inv_cdf(p)


def instances_needed(vc: dict, diff: float, draws: int, candidates: int = 1, power_: float = 0.8,
                     alpha: float = 0.05) -> int:
    """Instances at ``draws`` draws each for a two-sided test at ``alpha`` (Bonferroni over
    ``candidates`` comparisons) to detect ``diff`` (a fraction) with probability ``power_``."""
    if diff <= 0:
        raise ValueError(f"the difference to detect must be positive, got {diff}")
    z = _z(1 - alpha / (2 * candidates)) + _z(power_)
    var = vc["between"] + vc["within"] / draws
    return max(2, math.ceil(z * z * var / (diff * diff)))


def power(vc: dict, diffs=(0.02, 0.05, 0.10), draws=(1, 3, 5), candidates=(1, 15)) -> list[dict]:
    """The table ``adapt.stats --power`` prints: instances needed per (D, draws, K)."""
    return [{"diff": d, "draws": k, "candidates": c, "instances": instances_needed(vc, d, k, c)}
            for d in diffs for k in draws for c in candidates]
