"""The engine drives the table-top world like the navigation one: harness revisions side by side in
one batch, state-decided success, no recompilation for another revision."""

import json

import pytest

from adahvla_jax.evaluate import evaluate_candidates
from adahvla_jax import registry
from adahvla_jax.config import EnvConfig, EvalConfig, ExecutorConfig, RolloutConfig
from adahvla_jax.worlds import get_world, programs
from adahvla_jax.worlds.tabletop import segment as arm_segment


def _cfg(limit=2):
    return EvalConfig(env=EnvConfig(suite="arena-lh-l1", width=32, height=24),
                      rollout=RolloutConfig(repeats=1, max_decisions=30), limit=limit)


@pytest.mark.slow
def test_initial_and_single_vla_in_one_batch(tmp_path):
    cfg = _cfg()
    cands = {n: registry.resolve_harness(n, get_world("tabletop")) for n in ("initial", "single-vla")}
    assert cands["initial"].name == "initial_arm.py"
    outs = {n: tmp_path / n for n in cands}
    res = evaluate_candidates(cfg, cands, outs, show_progress=False)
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


@pytest.mark.slow
def test_another_revision_does_not_recompile(tmp_path):
    cfg = _cfg(limit=1)
    evaluate_candidates(cfg, {"a": registry.resolve_harness("initial", get_world("tabletop"))}, {"a": None},
                                 show_progress=False)
    before = programs.TRACES["count"]
    rev = tmp_path / "variant.py"
    rev.write_text(get_world("tabletop").harnesses["initial"].read_text().replace("max_retries: int = 3", "max_retries: int = 1"))
    evaluate_candidates(cfg, {"b": rev}, {"b": None}, show_progress=False)
    assert programs.TRACES["count"] == before


@pytest.mark.slow
def test_mjx_segment_compiles_once_and_matches_the_c_engine():
    """The full rollout path (camera, executor, IK, physics) on both backends: same instances,
    same queries, two segments; MJX compiles its segment program once."""
    import jax
    import numpy as np

    from envs_mjx.panda import suite
    from envs_mjx.panda.batch import BatchConfig, PandaBatch
    from executors.arena_procedural import ArenaProcedural
    from executors.arm import ArmIK
    from executors.base import Context

    insts = [suite.load("arena-lh-l1")["instances"][0], suite.load("arena-lh-l2")["instances"][0]]
    ex = ArenaProcedural(level="high")
    q = {k: np.stack([ex.encode(i["instruction"])[k] for i in insts]) for k in ex.encode("x")}
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    ee = {}
    for backend in ("mujoco", "mjx"):
        env = PandaBatch(BatchConfig(backend=backend), insts)
        seg = arm_segment.make_arm_segment(env, ex, ArmIK())
        carry = seg.init(keys)
        traces, poses = [], []
        for r in range(2):
            ctx = Context(np.full(2, r == 0), np.full(2, r == 0), np.full(2, 4, np.int32))
            carry, bd = seg.run(carry, q, ctx, np.ones(2, bool))
            traces.append(programs.TRACES["count"])
            poses.append(bd.poses)
        env.close()
        assert traces[0] == traces[1], f"{backend}: the second segment recompiled"
        ee[backend] = np.concatenate(poses)
    moved = np.linalg.norm(ee["mujoco"][-1, :, :3] - ee["mujoco"][0, :, :3], axis=-1)
    assert (moved > 0.05).all(), moved  # both arms are on their way
    err = np.abs(ee["mjx"] - ee["mujoco"]).max()
    assert err < 5e-3, f"end effector differs by {err:.4f} m between backends after 2 s"


@pytest.mark.slow
@pytest.mark.parametrize("executor", ["arena-procedural-low", "arena-tiny-vla"])
def test_a_rollout_does_not_depend_on_its_batch(executor):
    """Scored alone (20 rollouts) or beside another revision (40), the same instance, repeat and
    seed roll out bit for bit the same: every float of the outcome matches."""
    cfg = EvalConfig(env=EnvConfig(suite="arena-lh-l1", width=32, height=24), split="adapt", limit=10,
                              executor=ExecutorConfig(name=executor),
                              rollout=RolloutConfig(repeats=2, max_decisions=8))
    initial = registry.resolve_harness("initial", get_world("tabletop"))
    alone = evaluate_candidates(cfg, {"a": initial}, {}, show_progress=False)["a"]
    beside = evaluate_candidates(cfg, {"a": initial, "b": registry.resolve_harness("single-vla", get_world("tabletop"))},
                                          {}, show_progress=False)["a"]
    strip = lambda o: (o["instance_id"], o["repeat"], o["status"], o["decisions"], o["metrics"])  # noqa: E731
    assert [strip(o) for o in alone["per_instance"]] == [strip(o) for o in beside["per_instance"]]


def test_the_c_engine_calls_the_executor_on_chunks_and_an_instance_does_not_depend_on_its_batch(monkeypatch):
    """XLA's kernels pick their tiling from the row count, so the segment calls the executor + IK on
    CHUNK rows at a time: with CHUNK = 1 no call sees more than one row, and each instance of a
    batch of two rolls out bit for bit as it does alone."""
    import jax
    import numpy as np

    from envs_mjx.panda import suite
    from envs_mjx.panda.batch import BatchConfig, PandaBatch
    from executors.arena_procedural import ArenaProcedural
    from executors.arm import ArmIK
    from executors.base import Context

    monkeypatch.setattr(arm_segment, "CHUNK", 1)
    insts = suite.load("arena-lh-l2")["instances"][:2]
    ex = ArenaProcedural(level="high")
    keys = jax.random.split(jax.random.PRNGKey(0), 2)

    def roll(idx):
        env = PandaBatch(BatchConfig(width=32, height=24), [insts[i] for i in idx])
        seg = arm_segment.make_arm_segment(env, ex, ArmIK())
        rows, control = [], seg._control
        seg._control = lambda es, seg_, *a: rows.append(len(seg_)) or control(es, seg_, *a)
        q = {k: np.stack([ex.encode(insts[i]["instruction"])[k] for i in idx]) for k in ex.encode("x")}
        carry = seg.init(keys[np.array(idx)])
        n = len(idx)
        for r in range(2):
            carry, bd = seg.run(carry, q, Context(np.full(n, r == 0), np.full(n, r == 0), np.full(n, 4, np.int32)),
                                np.ones(n, bool))
        env.close()
        return bd, rows
    both, rows = roll([0, 1])
    assert rows and set(rows) == {1}
    for b in (0, 1):
        alone, _ = roll([b])
        for got, want in ((both.skills[:, b], alone.skills[:, 0]), (both.poses[:, b], alone.poses[:, 0]),
                          (both.qpos[b], alone.qpos[0]), (both.depth[b], alone.depth[0]),
                          (both.stopped[b], alone.stopped[0]), (both.failed[b], alone.failed[0])):
            np.testing.assert_array_equal(got, want)
