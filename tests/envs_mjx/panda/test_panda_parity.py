"""MJX vs the C engine on the Panda world: same instances, same ctrl, 0.5 s; one compiled program
(steps and camera together) keeps the MJX compile to one."""

import pytest
import jax
import jax.numpy as jnp
import numpy as np

from envs_mjx.panda import suite
from envs_mjx.panda.batch import BatchConfig, PandaBatch

QPOS_TOL = 1e-3  # rad / m after 0.5 s (measured 8e-5) of commanded arm motion (float32 MJX vs float64 C)
DEPTH_TOL = 2e-3  # metres, camera depth where both engines hit the same geom
STEPS = 10


@pytest.mark.slow
def test_mjx_matches_c_engine():
    insts = [suite.load("arena-lh-l1")["instances"][0], suite.load("arena-lh-l2")["instances"][2]]
    cfg = dict(width=8, height=6)
    c, x = PandaBatch(BatchConfig(backend="mujoco", **cfg), insts), PandaBatch(BatchConfig(backend="mjx", **cfg), insts)
    ctrl = c.home_ctrl.copy()
    ctrl[0, :2] += [0.3, 0.2]
    ctrl[1, [0, 3]] += [-0.3, 0.3]
    ctrl[:, 7] = [0.0, 0.02]
    s = c.init()
    for _ in range(STEPS):
        s = c.physics.step(s, ctrl, c.nsub)
    seg_c, depth_c, gid_c = c.frames_host(s)

    def run(model, qpos0, u, seg_table):
        d = x.physics.init(model, qpos0)
        d = jax.lax.fori_loop(0, STEPS, lambda _, dd: x.physics.step(model, dd, u, x.nsub), d)
        return d.qpos, x.frames_jax(model, d, seg_table)

    qx, (seg_x, depth_x, gid_x) = jax.jit(run)(x.physics.model, x.qpos0, jnp.asarray(ctrl, jnp.float32),
                                               jnp.asarray(x.seg_table))
    qc = c.physics.qpos(s)
    assert np.abs(qc[:, :7] - c.qpos0[:, :7]).max() > 0.1  # the arm moved
    err = np.abs(np.asarray(qx) - qc)
    assert err.max() < QPOS_TOL, f"max |dq| {err.max():.4g} at {np.unravel_index(err.argmax(), err.shape)}"
    agree = np.asarray(gid_x) == gid_c
    assert agree.mean() > 0.97
    dx = np.asarray(depth_x).reshape(gid_c.shape)[agree] - depth_c.reshape(gid_c.shape)[agree]
    assert np.abs(dx).max() < DEPTH_TOL
    c.close()
