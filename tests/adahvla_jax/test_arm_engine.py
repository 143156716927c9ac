"""The engine drives the table-top world like the navigation one: harness revisions side by side in
one batch, state-decided success, no recompilation for another revision."""

import json

from adahvla_jax import arm_segment, evaluate, registry
from adahvla_jax.engine import RolloutConfig
from envs_mjx.go2.nav_env import EnvConfig


def _cfg(limit=2):
    return evaluate.EvalConfig(env=EnvConfig(suite="arena-lh-l1", width=32, height=24),
                               rollout=RolloutConfig(repeats=1, max_decisions=30), limit=limit)


def test_initial_and_single_vla_in_one_batch(tmp_path):
    cfg = _cfg()
    cands = {n: registry.resolve_harness(n, "arena-lh-l1") for n in ("initial", "single-vla")}
    assert cands["initial"].name == "initial_arm.py"
    outs = {n: tmp_path / n for n in cands}
    res = evaluate.evaluate_candidates(cfg, cands, outs, show_progress=False)
    for name, r in res.items():
        assert r["metrics"][:2] == ["success", "goal_condition"] and r["n_rollouts"] == 2
        saved = json.loads((outs[name] / "results.json").read_text())
        assert saved["harness"] == name and len(list((outs[name] / "evidence").glob("*.msgpack"))) == 2
        for o in r["per_instance"]:
            m = o["metrics"]
            assert m["success"] == (m["declared_complete"] and m["goal_condition"])
            assert 0 <= m["stages_done"] <= 3 and o["decisions"] <= 30
    single = res["single-vla"]["per_instance"]
    # the stand-in follows two clauses at most; the single VLA's stop ends the episode early
    assert all(o["decisions"] < 30 for o in single)
    assert res["initial"]["stage_fraction"] >= res["single-vla"]["stage_fraction"]


def test_another_revision_does_not_recompile(tmp_path):
    cfg = _cfg(limit=1)
    evaluate.evaluate_candidates(cfg, {"a": registry.resolve_harness("initial", "arena-lh-l1")}, {"a": None},
                                 show_progress=False)
    before = arm_segment.TRACES["count"]
    rev = tmp_path / "variant.py"
    rev.write_text(registry.ARM_HARNESSES["initial"].read_text().replace("max_retries: int = 3", "max_retries: int = 1"))
    evaluate.evaluate_candidates(cfg, {"b": rev}, {"b": None}, show_progress=False)
    assert arm_segment.TRACES["count"] == before
