"""The intervals over instances and draws (adahvla_jax.stats): coverage by simulation, the
pairing refusal, and the power arithmetic against a closed form."""

import numpy as np
import pytest

from adahvla_jax.stats import (DrawMismatch, bootstrap_sr, independent_difference, instances_needed,
                               paired_difference, pooled, rows, variance_components)


def _row(p, draws, rng, seed=0):
    return {f"i{i}": {(seed, r): float(rng.random() < p_i) for r in range(draws)} for i, p_i in enumerate(p)}


def test_the_two_stage_interval_covers_the_true_sr_at_least_at_its_level():
    """Instances with heterogeneous success probabilities and 3 independent draws each: over 200
    simulated experiments the 95 % interval must hold the true SR in >= 93 % (it is built to be
    slightly conservative); an instance-only interval of one draw set would be checked the same way."""
    rng = np.random.default_rng(1)
    hits = 0
    for _ in range(200):
        p = rng.beta(2, 1, size=40)  # a new set of instances each time: instances are sampled too
        truth = p.mean()
        s = bootstrap_sr(_row(p, 3, rng), resamples=400, seed=int(rng.integers(1 << 30)))
        hits += s["low"] <= truth <= s["high"]
    assert hits / 200 >= 0.93


def test_a_harness_against_itself_at_disjoint_seeds_holds_zero_mostly():
    """The false-positive rate of independent_difference for the same harness at other draws."""
    rng = np.random.default_rng(2)
    p = rng.beta(2, 1, size=40)
    excl = 0
    for _ in range(100):
        a, b = _row(p, 3, rng, seed=0), _row(p, 3, rng, seed=3)
        excl += independent_difference(a, b, resamples=400)["excludes_zero"]
    assert excl <= 10


def test_paired_difference_needs_identical_draws():
    a = {"i0": {(0, 0): 1.0, (0, 1): 0.0}, "i1": {(0, 0): 1.0, (0, 1): 1.0}}
    b = {"i0": {(0, 0): 1.0, (0, 1): 1.0}, "i1": {(0, 0): 1.0, (0, 1): 1.0}}
    d = paired_difference(a, b)
    assert d["diff"] == pytest.approx(0.25) and d["n"] == 2 and d["draws"] == 2
    c = {"i0": {(0, 0): 1.0}, "i1": {(0, 0): 1.0}}  # the first repeat only: another set of draws
    with pytest.raises(DrawMismatch, match="other draws"):
        paired_difference(a, c)
    with pytest.raises(DrawMismatch):
        pooled([a, c])


def test_rows_refuse_two_rollouts_at_one_draw_and_read_old_files():
    per = [{"instance_id": "i0", "repeat": 0, "metrics": {"success": True}},
           {"instance_id": "i0", "repeat": 1, "seed": None, "metrics": {"success": False}}]
    assert rows(per) == {"i0": {(0, 0): 1.0, (0, 1): 0.0}}
    with pytest.raises(ValueError, match="two rollouts"):
        rows(per + per[:1])


def test_power_matches_the_normal_formula():
    vc = {"within": 0.27 ** 2, "between": 0.0}
    # ((1.96 + 0.8416) * 0.27 / 0.05)^2 = 228.9: the 5-point, one-draw figure
    assert instances_needed(vc, 0.05, 1) == 229
    assert instances_needed(vc, 0.05, 3) == 77
    assert instances_needed(vc, 0.05, 1, candidates=15) > 229


def test_variance_components_from_a_pilot_pair():
    rng = np.random.default_rng(3)
    p = rng.beta(2, 1, size=200)
    a, b = _row(p, 4, rng), _row(np.clip(p + 0.1, 0, 1), 4, rng)
    vc = variance_components(a, b)
    assert 0.02 < vc["observed_diff"] < 0.2 and vc["within"] > 0 and vc["draws"] == 4


def test_sign_test_is_exact_and_the_race_does_not_promote_on_sparse_discordance():
    from adapt.race import decide
    from adahvla_jax.stats import sign_test
    parent = {f"i{k}": {(0, 0): 0.0} for k in range(72)}
    child = {k: dict(v) for k, v in parent.items()}
    for k in range(5):  # five instances won, none lost: the bootstrap's interval excludes 0 ...
        child[f"i{k}"][(0, 0)] = 1.0
    s = sign_test(parent, child)
    assert (s["wins"], s["losses"]) == (5, 0) and s["p"] == pytest.approx(2 / 32)
    assert paired_difference(parent, child, level=1 - 0.05 / 3)["low"] > 0
    assert decide(parent, child, 3, last=False, min_gain=0.02)["call"] == "continue"  # ... but p = 0.0625
    for k in range(5, 9):
        child[f"i{k}"][(0, 0)] = 1.0
    assert decide(parent, child, 3, last=False, min_gain=0.02)["call"] == "better"  # 9 of 9: p = 0.0039
    assert sign_test(parent, parent) == {"wins": 0, "losses": 0, "p": 1.0}
