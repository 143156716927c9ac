"""Panda FK / differential IK: FK against MuJoCo, gravity hold, EE deltas tracked on the C engine."""

import jax
import mujoco
import numpy as np
import pytest

from envs_mjx.panda import suite, world
from envs_mjx.panda.batch import BatchConfig, PandaBatch
from executors import arm


def _random_states(n, seed=0):
    m, _ = world.build_model()
    d = mujoco.MjData(m)
    c = arm.chain()
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        d.qpos[:] = 0
        d.qpos[:7] = rng.uniform(c.lo, c.hi)
        d.qpos[7:9] = rng.uniform(0, 0.04, 2)
        d.qvel[:] = 0
        mujoco.mj_forward(m, d)
        sid = m.site(arm.EE_SITE).id
        out.append((d.qpos.copy(), d.site_xpos[sid].copy(), d.site_xmat[sid].reshape(3, 3).copy(), d.qfrc_bias[:7].copy()))
    return [np.stack(x) for x in zip(*out)]


def test_fk_matches_mujoco():
    q, pos, rot, _ = _random_states(16)
    p, r = arm.ee_pose(q)
    assert np.abs(np.asarray(p) - pos).max() < 1e-5
    assert np.abs(np.asarray(r) - rot).max() < 1e-5


def test_gravity_torque_matches_qfrc_bias():
    q, _, _, bias = _random_states(8, seed=1)
    g = jax.vmap(arm.gravity_torque)(q[:, :7])
    assert np.abs(np.asarray(g) - bias).max() < 0.05  # the fingers' slide is not modelled


@pytest.fixture(scope="module")
def batch():
    b = PandaBatch(BatchConfig(width=8, height=6), suite.load("arena-lh-l1")["instances"][:2])
    yield b
    b.close()


def _run(b, actions):
    ctrl, pose = jax.jit(arm.ArmIK().ctrl), jax.jit(arm.ee_pose)
    s = b.init()
    for _ in range(5):
        s = b.physics.step(s, b.home_ctrl, b.nsub)
    p0, r0 = (np.asarray(x) for x in pose(b.physics.qpos(s)))
    us = []
    for a in actions:
        u = np.asarray(ctrl(a, b.physics.qpos(s), b.physics.qvel(s)))
        us.append(u)
        s = b.physics.step(s, u, b.nsub)
    p, r = (np.asarray(x) for x in pose(b.physics.qpos(s)))
    return p0, r0, p, r, np.stack(us), s


def test_ee_deltas_are_tracked(batch):
    d = np.array([[0.006, 0.003, -0.006], [-0.005, -0.006, 0.003]], np.float32)
    acts = [np.concatenate([d * (k < 20), np.zeros((2, 3)), np.ones((2, 1))], 1).astype(np.float32) for k in range(26)]
    p0, r0, p, r, us, _ = _run(batch, acts)
    err = np.linalg.norm(p - (p0 + 20 * d), axis=-1)
    assert err.max() < 0.02, err  # 0.17 m commanded at 0.16 m/s
    assert np.abs(r - r0).max() < 0.08  # rotation delta 0: the hand keeps its orientation
    c = arm.chain()
    assert (us[:, :, :7] >= c.lo - 1e-6).all() and (us[:, :, :7] <= c.hi + 1e-6).all()
    assert np.allclose(us[:, :, 7], arm.GRIPPER_OPEN)


def test_zero_action_holds_and_limits_clip(batch):
    hold = [np.array([[0, 0, 0, 0, 0, 0, -1.0]] * 2, np.float32)] * 20
    p0, _, p, _, us, _ = _run(batch, hold)
    assert np.linalg.norm(p - p0, axis=-1).max() < 0.01  # gravity compensated: no sag
    assert np.allclose(us[:, :, 7], 0.0)
    big = arm.clip_action(np.array([[1.0, -1.0, 0.0, 3.0, 0.0, 0.0, 5.0]], np.float32))
    assert np.allclose(big[0, :3], [arm.MAX_POS_DELTA, -arm.MAX_POS_DELTA, 0])
    assert np.isclose(np.linalg.norm(big[0, 3:6]), arm.MAX_ROT_DELTA) and big[0, 6] == 1.0
    far = [np.array([[0.03, 0.03, 0.03, 0.2, 0.2, 0.2, 1.0]] * 2, np.float32)] * 40
    *_, us, _ = _run(batch, far)  # run into the workspace edge: targets stay inside ctrlrange
    c = arm.chain()
    assert (us[:, :, :7] >= c.lo - 1e-6).all() and (us[:, :, :7] <= c.hi + 1e-6).all()
