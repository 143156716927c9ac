"""Go2 joystick task on flat ground: track body-frame (vx, vy, yaw rate) commands. Brax ``Env`` API.

The training ground for the learned locomotion policy (executors/locomotion). Written against
``brax.envs.base.Env`` with MJX underneath (as mujoco_playground's MjxEnv does), so brax PPO and its
wrappers (episode, auto-reset, domain randomisation) run it unchanged. ``envs_mjx.go2.joystick_cpu``
is the same task on the C engine, for training on a CPU host (it overrides ``_start``,
``_advance``, ``_kick`` and ``_read``, the only places the physics is touched).

- Robot: the Menagerie ``go2_mjx.xml`` (shipped: envs_mjx.menagerie) on a floor plane, the same
  robot the navigation world steps. Training may use a coarser physics step (``sim_dt``) and
  floor-only contacts (``contacts="floor"``: no leg-leg pairs) for throughput; the policy is
  evaluated on the navigation world's model (0.002 s step, every contact) by
  ``executors.locomotion.evaluate``.
- Actions: joint-position targets ``home + action_scale * a``, a in [-1, 1]^12 in actuator order,
  held for ``ctrl_dt`` (50 Hz).
- Policy observation (``policy_obs``): computed from qpos / qvel alone (+ the command, and the last
  action if ``obs_last_action``), so the same function runs on the C engine: gravity and angular
  velocity come from the free joint, not from sensors. The actuators are position servos without
  internal state, so (qpos, qvel, command) is Markov and the last action is optional.
- Commands: a mix of NaVILA's mid-level commands (stop; 0.5 m/s forward; +-pi/6 rad/s turns)
  held for 0.5 / 1 / 1.5 s as NaVILA holds them, and uniform draws around them.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from functools import lru_cache

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import Env, State
from mujoco import mjx

from envs_mjx.go2.proprio import OBS_BLOCKS, PRIVILEGED_EXTRA, base_state, policy_obs  # noqa: F401
from envs_mjx.jax_setup import inline_lapack, physics_precision
from envs_mjx.physics import sane

FEET = ("FL", "FR", "RL", "RR")
FOOT_RADIUS = 0.0175
NAVILA_COMMANDS = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.0, math.pi / 6],
                            [0.0, 0.0, -math.pi / 6]], np.float32)


@dataclass(frozen=True)
class RewardScales:
    tracking_lin_vel: float = 1.5
    tracking_ang_vel: float = 0.8
    lin_vel_z: float = -0.5
    ang_vel_xy: float = -0.05
    orientation: float = -5.0
    base_height: float = -10.0
    torques: float = -2e-4
    energy: float = -1e-3
    action_rate: float = -0.01
    pose: float = 0.5
    dof_pos_limits: float = -1.0
    stand_still: float = -1.0
    termination: float = -1.0
    feet_slip: float = -0.1
    feet_clearance: float = -2.0
    feet_height: float = -0.2
    feet_air_time: float = 0.1


@dataclass(frozen=True)
class JoystickConfig:
    """Frozen and hashable (a static argument where needed)."""

    ctrl_dt: float = 0.02
    sim_dt: float = 0.004
    contacts: str = "floor"  # "floor": robot-floor pairs only; "all": as go2_mjx.xml
    action_scale: float = 0.5  # rad per unit action; at 0.3 PPO never found a forward gait (this model's
    # damping 2 and 24 N m limits held an open-loop trot near 0.25 m/s); at 0.5 it walked within 6.6M steps
    obs_last_action: bool = False
    obs_noise: float = 1.0  # scale of the per-block noise levels below
    noise_levels: tuple = (("linvel", 0.1), ("gyro", 0.2), ("gravity", 0.05), ("joint_pos", 0.03),
                           ("joint_vel", 1.5))
    # Commands: a share of exact zero / NaVILA commands, the rest uniform in these ranges.
    vx_range: tuple = (-0.2, 0.8)
    vy_range: tuple = (-0.2, 0.2)
    yaw_range: tuple = (-0.8, 0.8)
    p_stop: float = 0.15
    p_navila: float = 0.35
    p_vy_zero: float = 0.5  # of the uniform draws: NaVILA never asks for sideways motion
    hold_s: tuple = (0.5, 1.0, 1.5)  # NaVILA hold times; ...
    p_hold_navila: float = 0.5  # ... used this often, else uniform in long_hold_s
    long_hold_s: tuple = (1.5, 5.0)
    # Perturbations: a velocity kick on the trunk every push_interval_s.
    push_interval_s: tuple = (4.0, 9.0)
    push_speed: float = 0.5
    # Fall: trunk below this height or tilted more than acos(min_up) from upright; or diverged
    # physics: a speed above max_qvel (m/s, rad/s; the Go2's joints top out near 30 rad/s) or NaN.
    # MJX does not reset a state that blows up, and its huge finite observations would ruin the
    # observation normaliser of every environment (measured: an H100 run collapsed after 40M steps).
    fall_height: float = 0.15
    min_up: float = 0.5
    max_qvel: float = 100.0
    base_height_target: float = 0.27
    tracking_sigma: float = 0.25
    max_foot_height: float = 0.08
    reward_scales: RewardScales = field(default_factory=RewardScales)

    def to_dict(self) -> dict:
        return asdict(self)


def go2_xml_path() -> str:
    from envs_mjx.go2.world import menagerie_dir
    return str(menagerie_dir() / "go2_mjx.xml")


@lru_cache(maxsize=None)
def build_model(sim_dt: float = 0.002, contacts: str = "all", foot_sensors: bool = False) -> mujoco.MjModel:
    """go2_mjx.xml on a floor plane (the plane as the navigation world adds it). foot_sensors: also
    framepos sensors on the four foot sites, then actuatorfrc on every actuator, last in sensordata
    (what the C-engine env reads instead of MJX's data fields)."""
    if contacts not in ("all", "floor"):
        raise ValueError(f"unknown contacts mode {contacts!r}; known: all, floor")
    spec = mujoco.MjSpec.from_file(go2_xml_path())
    spec.option.timestep = sim_dt
    if contacts == "floor":  # contype 0 / conaffinity 1: meets the floor, never another robot geom
        for g in spec.geoms:
            if g.contype or g.conaffinity:
                g.contype, g.conaffinity = 0, 1
    spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05],
                            contype=1, conaffinity=1)
    if foot_sensors:
        for f in FEET:
            spec.add_sensor(type=mujoco.mjtSensor.mjSENS_FRAMEPOS, objtype=mujoco.mjtObj.mjOBJ_SITE, objname=f + "_foot")
        for a in spec.actuators:
            spec.add_sensor(type=mujoco.mjtSensor.mjSENS_ACTUATORFRC, objtype=mujoco.mjtObj.mjOBJ_ACTUATOR,
                            objname=a.name)
    return spec.compile()


@dataclass(frozen=True)
class Go2Constants:
    """Index sets and reference values read off the compiled model (numpy)."""

    home_qpos: np.ndarray  # [19]
    home_ctrl: np.ndarray  # [12], actuator order
    ctrl_lo: np.ndarray
    ctrl_hi: np.ndarray
    soft_lo: np.ndarray  # [12] joint limits (qpos order), 95 %
    soft_hi: np.ndarray
    foot_geoms: np.ndarray  # [4]
    foot_sites: np.ndarray  # [4]
    act_qadr: np.ndarray  # [12] qpos-joint index (0..11) driven by each actuator


def constants(model: mujoco.MjModel) -> Go2Constants:
    key = model.key("home")
    jr = model.jnt_range[1:]
    mid, half = jr.mean(1), (jr[:, 1] - jr[:, 0]) / 2
    return Go2Constants(
        home_qpos=key.qpos.astype(np.float32), home_ctrl=key.ctrl.astype(np.float32),
        ctrl_lo=model.actuator_ctrlrange[:, 0].astype(np.float32),
        ctrl_hi=model.actuator_ctrlrange[:, 1].astype(np.float32),
        soft_lo=(mid - 0.95 * half).astype(np.float32), soft_hi=(mid + 0.95 * half).astype(np.float32),
        foot_geoms=np.array([model.geom(f).id for f in FEET]),
        foot_sites=np.array([model.site(f + "_foot").id for f in FEET]),
        act_qadr=np.array([model.jnt_qposadr[model.actuator_trnid[a, 0]] - 7 for a in range(model.nu)]))


# --- observation pieces: envs_mjx.go2.proprio (brax-free, used by the shipped policy) ---------

def obs_size(config: JoystickConfig) -> int:
    return sum(n for _, n in OBS_BLOCKS) + (12 if config.obs_last_action else 0)


def noise_scale(config: JoystickConfig) -> np.ndarray:
    levels = dict(config.noise_levels)
    scale = np.concatenate([np.full(n, levels.get(name, 0.0)) for name, n in OBS_BLOCKS])
    if config.obs_last_action:
        scale = np.concatenate([scale, np.zeros(12)])
    return (scale * config.obs_noise).astype(np.float32)


def sample_command(config: JoystickConfig, key):
    """One command [3] and how many control steps it is held."""
    k_kind, k_nav, k_u, k_vy, k_hold, k_nh, k_long = jax.random.split(key, 7)
    u = jax.random.uniform(k_u, (3,), minval=jnp.array([config.vx_range[0], config.vy_range[0], config.yaw_range[0]]),
                           maxval=jnp.array([config.vx_range[1], config.vy_range[1], config.yaw_range[1]]))
    u = u.at[1].multiply(jax.random.uniform(k_vy) >= config.p_vy_zero)
    nav = jnp.asarray(NAVILA_COMMANDS)[jax.random.randint(k_nav, (), 1, len(NAVILA_COMMANDS))]
    r = jax.random.uniform(k_kind)
    cmd = jnp.where(r < config.p_stop, jnp.zeros(3), jnp.where(r < config.p_stop + config.p_navila, nav, u))
    nav_hold = jnp.asarray(config.hold_s)[jax.random.randint(k_nh, (), 0, len(config.hold_s))]
    long_hold = jax.random.uniform(k_long, minval=config.long_hold_s[0], maxval=config.long_hold_s[1])
    hold = jnp.where(jax.random.uniform(k_hold) < config.p_hold_navila, nav_hold, long_hold)
    return cmd, jnp.round(hold / config.ctrl_dt).astype(jnp.int32)


class Go2Joystick(Env):
    """Brax environment (single instance; brax's wrappers batch it)."""

    def __init__(self, config: JoystickConfig = JoystickConfig()):
        self.config = config
        self.mj_model = build_model(config.sim_dt, config.contacts)
        inline_lapack()
        self.sys = mjx.put_model(self.mj_model)  # `sys`: what brax's domain randomisation replaces
        self.c = constants(self.mj_model)
        self.nsub = int(round(config.ctrl_dt / config.sim_dt))
        self._noise = jnp.asarray(noise_scale(config))

    # brax Env interface
    @property
    def observation_size(self):
        n = obs_size(self.config)
        return {"state": (n,), "privileged_state": (n + PRIVILEGED_EXTRA,)}

    @property
    def action_size(self) -> int:
        return self.mj_model.nu

    @property
    def backend(self) -> str:
        return "mjx"

    # Physics access: MJX here; envs_mjx.go2.joystick_cpu overrides these four for the C engine.
    def _start(self, qpos, qvel, key):
        """The pipeline state at (qpos, qvel), home controls, kinematics computed."""
        del key  # the C engine draws its randomised model with it
        data = mjx.make_data(self.sys).replace(qpos=qpos, qvel=qvel, ctrl=jnp.asarray(self.c.home_ctrl))
        with physics_precision():
            return mjx.forward(self.sys, data)

    def _advance(self, data, ctrl):
        """Hold ctrl for one control step (nsub physics steps)."""
        with physics_precision():
            return jax.lax.fori_loop(0, self.nsub, lambda _, d: mjx.step(self.sys, d), data.replace(ctrl=ctrl))

    def _kick(self, data, dv):
        """Add dv [2] to the trunk's world-frame planar velocity."""
        return data.replace(qvel=data.qvel.at[0:2].add(dv))

    def _read(self, data):
        """(qpos, qvel, foot positions [4, 3], actuator forces [12])."""
        return data.qpos, data.qvel, data.site_xpos[self.c.foot_sites], data.actuator_force

    def _obs(self, data, info, key):
        c = self.c
        qpos, qvel, feet, tau = self._read(data)
        last = info["last_act"] if self.config.obs_last_action else None
        clean = policy_obs(qpos, qvel, info["command"], jnp.asarray(c.home_qpos), last)
        noisy = clean + self._noise * jax.random.uniform(key, clean.shape, minval=-1.0, maxval=1.0)
        feet_z = feet[:, 2]
        priv = jnp.concatenate([clean, info["last_act"], feet_z, (feet_z < FOOT_RADIUS + 0.01).astype(jnp.float32),
                                tau / 24.0, qpos[2:3], info["feet_air_time"]])
        return {"state": noisy, "privileged_state": priv}

    def reset(self, rng) -> State:
        cfg, c = self.config, self.c
        rng, k_xy, k_yaw, k_q, k_v, k_cmd, k_push, k_obs = jax.random.split(rng, 8)
        qpos = jnp.asarray(c.home_qpos)
        yaw = jax.random.uniform(k_yaw, minval=-math.pi, maxval=math.pi)
        qpos = qpos.at[0:2].add(jax.random.uniform(k_xy, (2,), minval=-0.5, maxval=0.5))
        qpos = qpos.at[3:7].set(jnp.array([jnp.cos(yaw / 2), 0.0, 0.0, jnp.sin(yaw / 2)]))
        qpos = qpos.at[7:].add(jax.random.uniform(k_q, (12,), minval=-0.1, maxval=0.1))
        qvel = jnp.zeros(self.mj_model.nv).at[0:6].set(jax.random.uniform(k_v, (6,), minval=-0.2, maxval=0.2))
        data = self._start(qpos, qvel, rng)
        cmd, hold = sample_command(cfg, k_cmd)
        info = {
            "rng": rng, "command": cmd, "cmd_steps": hold,
            "push_steps": self._push_interval(k_push),
            "last_act": jnp.zeros(12), "feet_air_time": jnp.zeros(4), "last_contact": jnp.ones(4, bool),
            "swing_peak": jnp.zeros(4), "feet_pos": self._read(data)[2],
        }
        obs = self._obs(data, info, k_obs)
        metrics = {k: jnp.zeros(()) for k in self._metric_names()}
        return State(data, obs, jnp.zeros(()), jnp.zeros(()), metrics, info)

    def _push_interval(self, key):
        lo, hi = self.config.push_interval_s
        return jnp.round(jax.random.uniform(key, minval=lo, maxval=hi) / self.config.ctrl_dt).astype(jnp.int32)

    @staticmethod
    def _metric_names():
        return ("lin_vel_err_per_step", "ang_vel_err_per_step", "r_tracking_lin_vel", "r_tracking_ang_vel",
                "r_feet_air_time", "r_action_rate", "r_orientation")

    def step(self, state: State, action) -> State:
        cfg, c, info = self.config, self.c, dict(state.info)
        rng, k_cmd, k_push, k_pdir, k_obs = jax.random.split(info["rng"], 5)
        data = state.pipeline_state

        # A velocity kick every few seconds (domain randomisation of the disturbance side).
        push_steps = info["push_steps"] - 1
        push = push_steps <= 0
        ang = jax.random.uniform(k_pdir, minval=-math.pi, maxval=math.pi)
        kick = cfg.push_speed * jax.random.uniform(k_push) * jnp.array([jnp.cos(ang), jnp.sin(ang)])
        data = self._kick(data, jnp.where(push, kick, 0.0))
        info["push_steps"] = jnp.where(push, self._push_interval(k_push), push_steps)

        ctrl = jnp.clip(jnp.asarray(c.home_ctrl) + cfg.action_scale * action, c.ctrl_lo, c.ctrl_hi)
        data = self._advance(data, ctrl)

        qpos, qvel, feet_pos, tau = self._read(data)
        linvel, gyro, gravity = base_state(qpos, qvel)
        feet_vel = (feet_pos - info["feet_pos"]) / cfg.ctrl_dt
        feet_z = feet_pos[:, 2]
        contact = feet_z < FOOT_RADIUS + 0.005  # the foot sites sit at the foot spheres' centres
        fall = (qpos[2] < cfg.fall_height) | (-gravity[2] < cfg.min_up) | ~sane(qpos, qvel, jnp, cfg.max_qvel)
        cmd = info["command"]

        # Gait bookkeeping (air time, swing peak) for the foot rewards.
        contact_filt = contact | info["last_contact"]
        air_time = info["feet_air_time"] + cfg.ctrl_dt
        first_contact = (info["feet_air_time"] > 0.0) & contact_filt
        swing_peak = jnp.maximum(info["swing_peak"], feet_z)
        moving = jnp.linalg.norm(cmd) > 0.05

        q, dq = qpos[7:], qvel[6:]
        r = {
            "tracking_lin_vel": jnp.exp(-jnp.sum((cmd[:2] - linvel[:2]) ** 2) / cfg.tracking_sigma),
            "tracking_ang_vel": jnp.exp(-((cmd[2] - gyro[2]) ** 2) / cfg.tracking_sigma),
            "lin_vel_z": qvel[2] ** 2,
            "ang_vel_xy": jnp.sum(gyro[:2] ** 2),
            "orientation": jnp.sum(gravity[:2] ** 2),
            "base_height": (qpos[2] - cfg.base_height_target) ** 2,
            "torques": jnp.sum(tau ** 2),
            "energy": jnp.sum(jnp.abs(dq[c.act_qadr] * tau)),
            "action_rate": jnp.sum((action - info["last_act"]) ** 2),
            "pose": jnp.exp(-jnp.sum(jnp.tile(jnp.array([1.0, 1.0, 0.1]), 4) * (q - c.home_qpos[7:]) ** 2)),
            "dof_pos_limits": jnp.sum(jnp.clip(c.soft_lo - q, 0.0) + jnp.clip(q - c.soft_hi, 0.0)),
            "stand_still": jnp.sum(jnp.abs(q - c.home_qpos[7:])) * (jnp.linalg.norm(cmd) < 0.01),
            "termination": fall.astype(jnp.float32),
            "feet_slip": jnp.sum(jnp.sum(feet_vel[:, :2] ** 2, -1) * contact),
            "feet_clearance": jnp.sum(jnp.abs(feet_z - cfg.max_foot_height)
                                      * jnp.sqrt(jnp.linalg.norm(feet_vel[:, :2], axis=-1) + 1e-6)),
            "feet_height": jnp.sum((swing_peak / cfg.max_foot_height - 1.0) ** 2 * first_contact),
            "feet_air_time": jnp.sum((air_time - 0.1) * first_contact) * moving,
        }
        scales = asdict(cfg.reward_scales)
        total = sum(scales[k] * v for k, v in r.items()) * cfg.ctrl_dt
        reward = jnp.nan_to_num(jnp.clip(total, 0.0, 1e4))

        info["feet_air_time"] = air_time * ~contact_filt
        info["swing_peak"] = swing_peak * ~contact_filt
        info["last_contact"] = contact
        info["last_act"] = action
        info["feet_pos"] = feet_pos
        # Hold the command, then draw the next one.
        new_cmd, new_hold = sample_command(cfg, k_cmd)
        cmd_steps = info["cmd_steps"] - 1
        expired = cmd_steps <= 0
        info["command"] = jnp.where(expired, new_cmd, cmd)
        info["cmd_steps"] = jnp.where(expired, new_hold, cmd_steps)
        info["rng"] = rng

        obs = jax.tree_util.tree_map(jnp.nan_to_num, self._obs(data, info, k_obs))
        metrics = {
            "lin_vel_err_per_step": jnp.linalg.norm(cmd[:2] - linvel[:2]),
            "ang_vel_err_per_step": jnp.abs(cmd[2] - gyro[2]),
            **{f"r_{k}": scales[k] * r[k] * cfg.ctrl_dt for k in
               ("tracking_lin_vel", "tracking_ang_vel", "feet_air_time", "action_rate", "orientation")},
        }
        metrics = {k: jnp.nan_to_num(v) for k, v in metrics.items()}
        return state.replace(pipeline_state=data, obs=obs, reward=reward, done=fall.astype(jnp.float32),
                             metrics=metrics, info=info)


RANDOMISED = ("geom_friction", "body_mass", "body_ipos", "actuator_gainprm", "actuator_biasprm", "dof_damping",
              "dof_armature")  # the model fields randomize draws


def randomize(model: mjx.Model, rng, foot_geoms: tuple = ()):
    """Per-environment physics draws (brax ``randomization_fn``, with ``foot_geoms`` bound by
    functools.partial): foot friction, link masses, trunk mass and centre of mass, actuator gain,
    joint damping and armature. rng: [N] keys. Returns the batched model and its vmap axes."""
    feet = np.asarray(foot_geoms, int)

    @jax.vmap
    def one(key):
        k = jax.random.split(key, 7)
        friction = model.geom_friction.at[feet, 0].set(jax.random.uniform(k[0], (len(feet),), minval=0.4, maxval=1.2))
        mass = model.body_mass * jax.random.uniform(k[1], model.body_mass.shape, minval=0.9, maxval=1.1)
        mass = mass.at[1].add(jax.random.uniform(k[2], minval=-1.0, maxval=2.0))
        ipos = model.body_ipos.at[1, 0:2].add(jax.random.uniform(k[3], (2,), minval=-0.03, maxval=0.03))
        kp_scale = jax.random.uniform(k[4], (model.nu,), minval=0.9, maxval=1.1)
        kp = model.actuator_gainprm[:, 0] * kp_scale
        gain = model.actuator_gainprm.at[:, 0].set(kp)
        bias = model.actuator_biasprm.at[:, 1].set(-kp)
        damping = model.dof_damping.at[6:].multiply(jax.random.uniform(k[5], (12,), minval=0.8, maxval=1.2))
        armature = model.dof_armature.at[6:].multiply(jax.random.uniform(k[6], (12,), minval=0.9, maxval=1.1))
        return friction, mass, ipos, gain, bias, damping, armature

    batched = model.tree_replace(dict(zip(RANDOMISED, one(rng))))
    axes = jax.tree_util.tree_map(lambda _: None, model).tree_replace({n: 0 for n in RANDOMISED})
    return batched, axes

