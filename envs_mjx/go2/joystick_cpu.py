"""The Go2 joystick task on the C engine, for training on a CPU host. Brax ``Env`` API.

Same task, rewards, observations and commands as ``envs_mjx.go2.joystick.Go2Joystick`` (it only
overrides the physics access); the physics is C MuJoCo, batched over threads with
``mujoco.rollout`` and reached from the jitted brax step through ``jax.pure_callback``. On a
2-core CPU brax PPO trains on it at about 7k env-steps/s, against 2.4k on MJX there.

Differences from the MJX env, each a consequence of the C engine:
- Domain randomisation happens on the host: ``n_models`` MjModels drawn once with the same
  ``randomize`` draws, and each environment takes one at reset (``model`` in the pipeline state).
  Pass no ``randomization_fn`` to brax.
- Foot positions and actuator forces come from sensors the C model adds (framepos, actuatorfrc).
  MuJoCo computes sensors at the start of a step, so after a control step they are one physics
  step (``sim_dt``) old; qpos / qvel, and so the policy observation, are current.
- A state whose accelerations blow up comes back as NaN (the C engine would silently reset it),
  which the task's finite check turns into a fall.
"""

from __future__ import annotations

import copy
import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from envs_mjx.go2 import joystick as J

_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS


@struct.dataclass
class CState:
    x: jnp.ndarray  # [nstate] the C engine's full-physics state (time, qpos, qvel, ...)
    feet: jnp.ndarray  # [4, 3] foot positions (one physics step old after a control step)
    tau: jnp.ndarray  # [12] actuator forces (likewise)
    model: jnp.ndarray  # () which randomised model this environment steps


class Go2JoystickCPU(J.Go2Joystick):
    """``Go2Joystick`` with C MuJoCo underneath (see the module docstring)."""

    def __init__(self, config: J.JoystickConfig = J.JoystickConfig(), n_models: int = 256, seed: int = 0,
                 nthread: int | None = None):
        super().__init__(config)
        from mujoco import rollout
        base = J.build_model(config.sim_dt, config.contacts, foot_sensors=True)
        self.n_sens = base.nsensordata
        self.sens_feet = slice(self.n_sens - 12 - 12, self.n_sens - 12)
        self.models = self._randomised(base, n_models, seed)
        self.nstate = mujoco.mj_stateSize(base, _STATE)
        self.nthread = nthread or max(1, min(os.cpu_count() or 1, 8))
        self._datas = [mujoco.MjData(base) for _ in range(self.nthread)]
        self._scratch = mujoco.MjData(base)
        self._rollout = rollout.Rollout(nthread=self.nthread)

    def _randomised(self, base, n, seed):
        """n copies of base with ``randomize``'s per-environment draws written in (model 0: none)."""
        batched, _ = J.randomize(mjx.put_model(base), jax.random.split(jax.random.PRNGKey(seed), n),
                                 tuple(int(g) for g in self.c.foot_geoms))
        fields = {k: np.asarray(getattr(batched, k)) for k in J.RANDOMISED}
        models = []
        for i in range(n):
            m = copy.deepcopy(base)
            if i:
                for k, v in fields.items():
                    getattr(m, k)[:] = v[i]
            models.append(m)
        return models

    # -- host side ----------------------------------------------------------------------------
    def _host_start(self, model, qpos, qvel, ctrl):
        model, qpos, qvel, ctrl = (np.asarray(a) for a in (model, qpos, qvel, ctrl))
        lead = model.shape
        model, qpos, qvel, ctrl = (model.reshape(-1), qpos.reshape(-1, qpos.shape[-1]),
                                   qvel.reshape(-1, qvel.shape[-1]), ctrl.reshape(-1, ctrl.shape[-1]))
        x = np.zeros((len(model), self.nstate))
        sens = np.zeros((len(model), self.n_sens))
        d = self._scratch
        for b, k in enumerate(model):
            m = self.models[int(k)]
            mujoco.mj_resetData(m, d)
            d.qpos[:], d.qvel[:], d.ctrl[:] = qpos[b], qvel[b], ctrl[b]
            mujoco.mj_forward(m, d)
            mujoco.mj_getState(m, d, x[b], _STATE)
            sens[b] = d.sensordata
        return x.reshape(*lead, -1).astype(np.float32), sens.reshape(*lead, -1).astype(np.float32)

    def _host_step(self, model, x, ctrl):
        model, x, ctrl = np.asarray(model), np.asarray(x, np.float64), np.asarray(ctrl, np.float64)
        lead = model.shape
        model, x, ctrl = model.reshape(-1), x.reshape(-1, self.nstate), ctrl.reshape(-1, ctrl.shape[-1])
        models = [self.models[int(k)] for k in model]
        control = np.repeat(ctrl[:, None, :], self.nsub, axis=1)
        out, sens = self._rollout.rollout(models, self._datas, x, control)
        new = out[:, -1].copy()
        blown = ~(new[:, 0] > x[:, 0] + (self.nsub - 0.5) * self.mj_model.opt.timestep) | ~np.isfinite(new).all(1)
        new[blown] = np.nan
        new[:, 0] = 0.0  # time is not part of the task; keep it small so float32 keeps its steps exact
        return new.reshape(*lead, -1).astype(np.float32), sens[:, -1].reshape(*lead, -1).astype(np.float32)

    # -- the four physics-access methods of Go2Joystick ---------------------------------------
    def _callback(self, fn, model, *args):
        """fn on the host for the whole batch (vmapped environments arrive as one call)."""
        shapes = (jax.ShapeDtypeStruct((self.nstate,), jnp.float32), jax.ShapeDtypeStruct((self.n_sens,), jnp.float32))
        x, sens = jax.pure_callback(fn, shapes, model, *args, vmap_method="broadcast_all")
        return CState(x=x, feet=sens[self.sens_feet].reshape(4, 3), tau=sens[self.n_sens - 12:], model=model)

    def _start(self, qpos, qvel, key):
        model = jax.random.randint(jax.random.fold_in(key, 7), (), 0, len(self.models))
        return self._callback(self._host_start, model, qpos, qvel, jnp.asarray(self.c.home_ctrl))

    def _advance(self, data, ctrl):
        return self._callback(self._host_step, data.model, data.x, ctrl)

    def _kick(self, data, dv):
        nq = self.mj_model.nq
        return data.replace(x=data.x.at[1 + nq:3 + nq].add(dv))

    def _read(self, data):
        nq, nv = self.mj_model.nq, self.mj_model.nv
        return data.x[1:1 + nq], data.x[1 + nq:1 + nq + nv], data.feet, data.tau
