"""The two physics backends: same MJCF, same per-instance layouts, same camera; parity over a
short horizon (stated tolerances below)."""

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs_mjx.go2 import constants as C
from envs_mjx.go2 import suite
from envs_mjx.go2.nav_env import BatchConfig, NavBatch

POS_TOL = 0.01  # metres after 1 s of commanded motion (float32 MJX vs float64 C)
DIST_TOL = 1e-3  # metres, camera depth


def _batch(backend, body="base", n=3, width=16, height=12):
    d = suite.load()
    layouts = {lay["name"]: lay for lay in d["layouts"]}
    by_layout = {}
    for inst in d["instances"]:  # instances of different layouts in one batch
        by_layout.setdefault(inst["layout"], inst)
    insts = list(by_layout.values())[:n]
    return NavBatch(BatchConfig(body=body, backend=backend, width=width, height=height), insts, layouts)


def test_layouts_differ_within_one_batch():
    env = _batch("mujoco")
    pos = np.stack([m.geom_pos for m in env.physics.models])
    assert len({p.tobytes() for p in pos}) == env.batch


@pytest.fixture(scope="module")
def both():
    """The same instances on both engines, with MJX's initial state and physics step compiled once
    for every test here (run eagerly, mjx.forward alone compiles some 1,900 small programs)."""
    c, x = _batch("mujoco"), _batch("mjx")
    jitted = SimpleNamespace(d0=jax.jit(x.physics.init)(x.physics.model, x.qpos0),
                             step=jax.jit(lambda m, dd, u: x.physics.step(m, dd, u, x.nsub)))
    return c, x, jitted


@pytest.mark.slow
def test_camera_parity(both):
    c, x, jx = both
    s = c.init()
    seg_c, depth_c, gid_c = c.frames_host(s)
    d = jx.d0
    seg_x, depth_x, gid_x = jax.jit(lambda m, dd: x.frames_jax(m, dd, jnp.asarray(x.seg_table)))(x.physics.model, d)
    assert (np.asarray(gid_x) == gid_c).mean() > 0.99
    agree = np.asarray(gid_x) == gid_c
    assert np.abs(np.asarray(depth_x).reshape(gid_c.shape)[agree] - depth_c.reshape(gid_c.shape)[agree]).max() < DIST_TOL
    assert (seg_c >= C.SEG_OBJECT_BASE).any() or (seg_c == C.SEG_WALL).any()  # it sees the world


@pytest.mark.slow
def test_motion_parity(both):
    c, x, jx = both
    ctrl = np.array([[0.5, 0.0, 0.0], [0.0, 0.0, 0.5], [0.3, -0.2, 0.2]])
    s = c.init()
    d = jx.d0
    for _ in range(50):  # 1 s at 50 Hz
        s = c.physics.step(s, ctrl, c.nsub)
        d = jx.step(x.physics.model, d, jnp.asarray(ctrl, jnp.float32))
    qc, qx = c.physics.qpos(s), np.asarray(d.qpos)
    moved = np.abs(qc - c.qpos0).max()
    assert moved > 0.2
    assert np.abs(qc - qx).max() < POS_TOL


def test_walls_stop_the_base():
    c = _batch("mujoco", n=1)
    s = c.init()
    x0 = c.physics.qpos(s)[0].copy()
    yaw = x0[2]
    ctrl = np.array([[np.cos(yaw), np.sin(yaw), 0.0]])  # 1 m/s straight ahead for 20 s
    for _ in range(1000):
        s = c.physics.step(s, ctrl, c.nsub)
    xy = c.physics.qpos(s)[0, :2]
    lay = next(lay for lay in suite.load()["layouts"] if lay["name"] == c.instances[0]["layout"])
    w = np.array(lay["walls"])
    inside = (w[:, [0, 2]].min() - 0.01 < xy[0] < w[:, [0, 2]].max() + 0.01
              and w[:, [1, 3]].min() - 0.01 < xy[1] < w[:, [1, 3]].max() + 0.01)
    assert inside, f"the robot left the building: {xy}"
    assert np.linalg.norm(xy - x0[:2]) < 20.0 - 1.0  # something stopped it


def test_c_engine_states_do_not_depend_on_its_thread_count():
    d = suite.load()
    layouts = {lay["name"]: lay for lay in d["layouts"]}
    insts = d["instances"][:24]  # more than the few a pool is skipped for
    runs = []
    for nthread in (1, 2):
        c = NavBatch(BatchConfig(backend="mujoco", width=16, height=12, nthread=nthread), insts, layouts)
        s = c.init()
        yaw = c.physics.qpos(s)[:, 2]
        for t in range(150):  # forward, then turning into whatever is near: contacts included
            ctrl = np.stack([np.cos(yaw), np.sin(yaw), np.full_like(yaw, 0.5 if t > 75 else 0.0)], -1)
            s = c.physics.step(s, ctrl, c.nsub)
        runs.append((s, c.frames_host(s)))
        c.close()
    (s1, f1), (s2, f2) = runs
    assert np.array_equal(s1, s2) and all(np.array_equal(a, b) for a, b in zip(f1, f2))


def test_c_engine_blow_up_is_reported_not_hidden():
    c = _batch("mujoco", n=2)
    s = c.init()
    s[1, 1 + c.model.nq:1 + c.model.nq + c.model.nv] = 1e30  # absurd velocity: the engine resets it
    s = c.physics.step(s, np.zeros((2, c.model.nu)), c.nsub)
    assert np.isfinite(s[0]).all()
    assert not np.isfinite(s[1]).all()


def test_a_diverged_state_is_not_sane_though_finite(both):
    from envs_mjx.physics import MAX_SPEED, sane
    _, x, jx = both
    d = jx.d0
    d = d.replace(qvel=d.qvel.at[1].set(1e5))  # finite but absurd: MJX steps it without a NaN
    d = jx.step(x.physics.model, d, jnp.zeros((3, x.model.nu), jnp.float32))
    assert bool(jnp.isfinite(d.qpos).all()) and bool(jnp.isfinite(d.qvel).all())
    np.testing.assert_array_equal(np.asarray(sane(d.qpos, d.qvel, jnp)), [True, False, True])
    q, v = np.zeros((3, 2)), np.array([[0.5, -2.0], [MAX_SPEED * 2, 0.0], [np.nan, 0.0]])
    np.testing.assert_array_equal(sane(q, v), [True, False, False])


def test_go2_stance_holds_on_the_c_engine():
    c = _batch("mujoco", body="go2", n=1)
    s = c.init()
    home = c.model.key("home").ctrl[None]
    for _ in range(100):  # 2 s
        s = c.physics.step(s, home, c.nsub)
    z = c.physics.qpos(s)[0, 2]
    assert 0.2 < z < 0.4, f"trunk height {z}: the stance did not hold"
