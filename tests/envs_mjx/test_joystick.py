"""The Go2 joystick task: model, observation maths, command sampler, brax env step."""

import functools
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs_mjx.go2 import joystick as J


def test_models_put_the_go2_on_a_floor_with_the_asked_step_and_contacts():
    full = J.build_model(0.002, "all")
    fast = J.build_model(0.004, "floor")
    assert full.opt.timestep == 0.002 and fast.opt.timestep == 0.004
    floor = fast.geom("floor").id
    for m in (full, fast):
        assert m.nq == 19 and m.nu == 12 and m.geom("floor").id >= 0
    robot = [g for g in range(fast.ngeom) if g != floor and (fast.geom_contype[g] or fast.geom_conaffinity[g])]
    # floor mode: robot geoms meet the floor (its contype) but never each other (contype 0)
    assert robot and all(fast.geom_contype[g] == 0 and fast.geom_conaffinity[g] == 1 for g in robot)
    c = J.constants(full)
    assert c.foot_geoms.tolist() == [full.geom(f).id for f in J.FEET]
    np.testing.assert_allclose(c.home_ctrl, full.key("home").ctrl)
    # actuator a drives qpos joint act_qadr[a]; go2_mjx lists actuators FR, FL, RR, RL
    assert c.act_qadr.tolist() == [3, 4, 5, 0, 1, 2, 9, 10, 11, 6, 7, 8]
    with pytest.raises(ValueError, match="known: all, floor"):
        J.build_model(0.002, "none")


def test_policy_obs_from_qpos_qvel_matches_the_imu_sensors():
    """gyro / gravity / body velocity computed from the free joint equal what go2_mjx's sensors
    read, so the policy needs no sensors (it runs on the C engine from qpos / qvel)."""
    m = J.build_model(0.002, "all")
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    q = rng.normal(size=4)
    d.qpos[:] = m.key("home").qpos
    d.qpos[2] = 0.5
    d.qpos[3:7] = q / np.linalg.norm(q)
    d.qvel[:] = rng.normal(size=m.nv)
    mujoco.mj_forward(m, d)
    linvel, gyro, gravity = (np.asarray(x) for x in J.base_state(jnp.asarray(d.qpos), jnp.asarray(d.qvel)))
    sens = lambda name: d.sensor(name).data  # noqa: E731
    np.testing.assert_allclose(gyro, sens("gyro"), atol=1e-5)
    rot = d.xmat[1].reshape(3, 3)
    np.testing.assert_allclose(gravity, rot.T @ np.array([0, 0, -1.0]), atol=1e-5)
    np.testing.assert_allclose(linvel, rot.T @ d.qvel[0:3], atol=1e-5)
    obs = np.asarray(J.policy_obs(jnp.asarray(d.qpos), jnp.asarray(d.qvel), jnp.ones(3), jnp.asarray(m.key("home").qpos)))
    assert obs.shape == (sum(n for _, n in J.OBS_BLOCKS),) == (J.obs_size(J.JoystickConfig()),)
    np.testing.assert_allclose(obs[24:36], d.qvel[6:], atol=1e-5)


def test_commands_cover_navila_and_a_range_around_it():
    cfg = J.JoystickConfig()
    cmd, hold = jax.vmap(functools.partial(J.sample_command, cfg))(jax.random.split(jax.random.PRNGKey(0), 20000))
    cmd, hold = np.asarray(cmd), np.asarray(hold)
    stop = np.all(cmd == 0, -1)
    fwd = np.all(np.isclose(cmd, [0.5, 0, 0]), -1)
    turn = (cmd[:, 0] == 0) & (cmd[:, 1] == 0) & np.isclose(np.abs(cmd[:, 2]), math.pi / 6)
    assert abs(stop.mean() - cfg.p_stop) < 0.02
    assert abs(fwd.mean() - cfg.p_navila / 3) < 0.02 and abs(turn.mean() - 2 * cfg.p_navila / 3) < 0.02
    other = ~(stop | fwd | turn)
    assert cmd[other, 0].min() >= cfg.vx_range[0] and cmd[other, 0].max() <= cfg.vx_range[1]
    assert np.abs(cmd[other, 1]).max() <= cfg.vy_range[1] and np.abs(cmd[other, 2]).max() <= cfg.yaw_range[1]
    assert 0.4 < (cmd[other, 1] == 0).mean() < 0.6  # half the uniform draws have no sideways part
    held_s = hold * cfg.ctrl_dt
    assert held_s.min() >= 0.5 - 1e-6 and held_s.max() <= cfg.long_hold_s[1] + 1e-6
    assert np.isin(np.round(held_s, 2), [0.5, 1.0, 1.5]).mean() > 0.4  # NaVILA's hold times


@pytest.mark.slow
def test_env_steps_under_brax_wrappers_with_domain_randomisation():
    from brax.envs.wrappers.training import wrap
    env = J.Go2Joystick(J.JoystickConfig(sim_dt=0.004))
    B = 4
    rand = functools.partial(J.randomize, foot_geoms=tuple(int(g) for g in env.c.foot_geoms))
    w = wrap(env, episode_length=50, randomization_fn=functools.partial(rand, rng=jax.random.split(jax.random.PRNGKey(0), B)))
    s = jax.jit(w.reset)(jax.random.split(jax.random.PRNGKey(1), B))
    step = jax.jit(w.step)
    for _ in range(3):
        s = step(s, jnp.zeros((B, env.action_size)))
    assert s.obs["state"].shape == (B, *env.observation_size["state"])
    assert s.obs["privileged_state"].shape == (B, *env.observation_size["privileged_state"])
    assert bool(jnp.isfinite(s.obs["state"]).all()) and bool(jnp.isfinite(s.reward).all())
    assert not bool(s.done.any())  # the home pose stands
    assert float(s.reward.min()) >= 0.0
    assert set(s.metrics) >= {"lin_vel_err_per_step", "ang_vel_err_per_step"}
    # Diverged physics (huge but finite speeds, as MJX leaves them: here a trunk flung upwards, still
    # upright and above fall height) ends the episode as a fall; brisk but sane speeds do not.
    qvel = s.pipeline_state.qvel.at[:, 2].set(jnp.array([0.0, 1e3, 0.5, 1e3]))
    qvel = qvel.at[:, 6:].add(jnp.array([0.0, 0.0, 10.0, 0.0])[:, None])
    s = step(s.replace(pipeline_state=s.pipeline_state.replace(qvel=qvel)), jnp.zeros((B, env.action_size)))
    np.testing.assert_array_equal(np.asarray(s.done), [0.0, 1.0, 0.0, 1.0])
    sys_v = w.env.env._sys_v  # per-env physics draws differ
    assert float(jnp.std(sys_v.body_mass[:, 1])) > 0 and float(jnp.std(sys_v.actuator_gainprm[:, 0, 0])) > 0
    np.testing.assert_allclose(sys_v.actuator_biasprm[:, :, 1], -sys_v.actuator_gainprm[:, :, 0])


@pytest.mark.slow
def test_c_engine_env_tracks_the_mjx_env_and_randomises_on_the_host():
    from brax.envs.wrappers.training import wrap

    from envs_mjx.go2.joystick_cpu import Go2JoystickCPU
    cfg = J.JoystickConfig(sim_dt=0.004)
    # 4 models: the draws of the brax test above (4 environments), compiled once for both
    mjx_env, c_env = J.Go2Joystick(cfg), Go2JoystickCPU(cfg, n_models=4, nthread=1)
    # Same start, same actions, model 0 (not randomised): the two engines' contact solvers agree to
    # a few centimetres over half a second of stepping.
    key = jax.random.PRNGKey(3)
    sm = jax.jit(mjx_env.reset)(key)
    qpos, qvel = mjx_env._read(sm.pipeline_state)[:2]
    sc = sm.replace(pipeline_state=c_env._start(qpos, qvel, key).replace(model=jnp.array(0)))
    step_m, step_c = jax.jit(mjx_env.step), jax.jit(c_env.step)
    for t in range(25):
        a = 0.3 * jnp.sin(jnp.arange(12.0) + 0.2 * t)
        sm, sc = step_m(sm, a), step_c(sc, a)
    (qm, _, feet_m, _), (qc, _, feet_c, _) = mjx_env._read(sm.pipeline_state), c_env._read(sc.pipeline_state)
    assert float(jnp.abs(qm - qc).max()) < 0.05
    assert float(jnp.abs(feet_m - feet_c).max()) < 0.05  # the C env's foot sensors lag one physics step
    assert abs(float(sm.reward) - float(sc.reward)) < 0.1 * abs(float(sm.reward))
    # Host-side randomisation: model 0 is the nominal one, the others differ as randomize draws.
    masses = np.array([m.body_mass[1] for m in c_env.models])
    assert masses[0] == c_env.mj_model.body_mass[1] and np.std(masses[1:]) > 0
    for m in c_env.models:
        np.testing.assert_allclose(m.actuator_biasprm[:, 1], -m.actuator_gainprm[:, 0])
    # Batched under brax's wrappers (pure_callback under vmap): environments draw different models.
    B = 16
    w = wrap(c_env, episode_length=50)
    s = jax.jit(w.reset)(jax.random.split(jax.random.PRNGKey(1), B))
    s = jax.jit(w.step)(s, jnp.zeros((B, 12)))
    assert s.obs["state"].shape == (B, *c_env.observation_size["state"]) and not bool(s.done.any())
    assert len(np.unique(np.asarray(s.pipeline_state.model))) > 1
    # A state that blows up comes back as NaN and ends its episode as a fall.
    bad = sc.replace(pipeline_state=sc.pipeline_state.replace(x=sc.pipeline_state.x.at[20:38].set(1e12)))
    assert float(step_c(bad, jnp.zeros(12)).done) == 1.0


def _tf32(x):
    """float32 rounded to TF32 (10 mantissa bits, to nearest): what an H100's default dot reads."""
    if x.dtype != jnp.float32:
        return x
    b = jax.lax.bitcast_convert_type(x, jnp.uint32)
    return jax.lax.bitcast_convert_type((b + jnp.uint32(0x1000)) & jnp.uint32(0xFFFFE000), jnp.float32)


@pytest.mark.slow
def test_go2_physics_survives_gpu_matmul_rounding_because_it_asks_for_full_float32(monkeypatch):
    """Emulates the GPU's default float32 dot on the CPU (inputs rounded to TF32 unless a dot asks
    for more): with the physics step traced at the platform's default precision, randomised Go2
    environments under random actions blow up at once; traced in full float32, none does. Both
    start from one reset, traced in full float32 (that every dot of the env's reset asks for it is
    test_jax_setup's HLO check), so each precision compiles only its step."""
    from jax._src.lax import lax as lax_impl

    from envs_mjx import jax_setup
    from envs_mjx.physics import sane
    dot = lax_impl.dot_general

    def gpu_like(lhs, rhs, *args, **kw):
        if kw.get("precision") is None and jax.config.jax_default_matmul_precision in (None, "default"):
            lhs, rhs = _tf32(jnp.asarray(lhs)), _tf32(jnp.asarray(rhs))
        return dot(lhs, rhs, *args, **kw)
    monkeypatch.setattr(lax_impl, "dot_general", gpu_like)
    B, steps = 256, 3
    keys = jax.random.split(jax.random.PRNGKey(0), B)
    actions = jnp.tanh(jax.random.normal(jax.random.PRNGKey(1), (steps, B, 12)))
    env = J.Go2Joystick(J.JoystickConfig(sim_dt=0.004))
    sys_b, axes = J.randomize(env.sys, keys, tuple(int(g) for g in env.c.foot_geoms))

    def with_sys(fn):  # as brax's domain-randomisation wrapper runs an env: its sys vmapped
        def run(s, *a):
            env.sys = s
            return fn(*a)
        return run
    start = jax.jit(jax.vmap(with_sys(env.reset), in_axes=(axes, 0)))(sys_b, keys)
    blown = {}
    for precision in ("default", "highest"):
        monkeypatch.setattr(jax_setup, "PHYSICS_MATMUL_PRECISION", precision)
        step = jax.jit(jax.vmap(with_sys(env.step), in_axes=(axes, 0, 0)))
        s, bad = start, np.zeros(B, bool)
        for t in range(steps):
            s = step(sys_b, s, actions[t])
            d = s.pipeline_state
            bad |= ~sane(np.asarray(d.qpos), np.asarray(d.qvel), np, env.config.max_qvel)
        blown[precision] = int(bad.sum())
    assert blown["default"] >= 5, blown  # the hazard is real under TF32 rounding
    assert blown["highest"] == 0, blown
