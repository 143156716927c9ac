"""One physics interface, two engines: MJX (vmapped JAX, for accelerators) and the C engine (batched
over threads with ``mujoco.rollout``, for CPU hosts). Same MJCF, same per-instance model fields,
same ray-cast camera.

Per-instance models: every instance shares the compiled model's structure; the fields in
``fields`` ([B, ...] arrays, e.g. geom poses of its layout) are what differ. MJX vmaps over them
as a batched model; the C engine keeps one MjModel per instance.

``MjxPhysics`` methods are pure JAX (no jit here: the rollout engine decides what to jit).
``CPhysics`` methods are host code over numpy arrays.
"""

from __future__ import annotations

import copy
import os
from dataclasses import dataclass

import mujoco
import numpy as np

from envs_mjx.jax_setup import inline_lapack, physics_precision
from envs_mjx.ray_scene import ray_scene

BACKENDS = ("mjx", "mujoco")
_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS
# A speed (m/s or rad/s, any degree of freedom) far above anything these robots or their objects
# do. MJX leaves a blown-up state finite but huge (seen at 1e6-1e13); the C engine resets it.
MAX_SPEED = 1e3


def sane(qpos, qvel, xp=np, max_speed: float = MAX_SPEED):
    """Per instance [B]: every position finite and every speed below max_speed (NaN fails)."""
    return xp.isfinite(qpos).all(axis=-1) & (xp.abs(qvel) < max_speed).all(axis=-1)


def default_backend() -> str:
    """`mjx` when JAX sees an accelerator, else the C engine (MJX on a CPU is 10-20x slower)."""
    import jax
    return "mjx" if jax.default_backend() in ("gpu", "tpu", "cuda", "rocm") else "mujoco"


def check_backend(name: str) -> str:
    if name not in BACKENDS:
        raise ValueError(f"unknown physics backend {name!r}; known: {', '.join(BACKENDS)}")
    return name


@dataclass(frozen=True)
class Camera:
    """A ray-cast camera fixed to one body: ray directions [R, 3] in that body's frame."""

    body: int
    offset: np.ndarray  # [3] in the body frame
    rays: np.ndarray  # [R, 3] unit vectors in the body frame
    geomgroup: tuple  # which geom groups the camera sees
    range: float  # distance reported where nothing is hit


class MjxPhysics:
    """MJX (JAX implementation). Data is an ``mjx.Data`` with a leading batch axis.

    The batched model is an explicit argument of every method, so one compiled program serves
    any batch of instances with the same structure (layouts are data, not constants)."""

    def __init__(self, model: mujoco.MjModel, fields: dict, camera: Camera):
        import jax
        import jax.numpy as jnp
        from mujoco import mjx

        inline_lapack()  # batched Cholesky on a small CPU host deadlocks without it
        self.mj_model = model
        self.batch = len(next(iter(fields.values())))
        self.fields = fields  # host copies ([B, ...]): per-instance C models where one is needed (e.g. rendering)
        base = mjx.put_model(model)
        batched = {k: jnp.asarray(v, dtype=getattr(base, k).dtype) for k, v in fields.items()}
        self.model = base.tree_replace(batched)
        axes = jax.tree_util.tree_map(lambda _: None, base)
        self.model_axes = axes.tree_replace({k: 0 for k in fields})
        self.camera = camera
        self._rays = np.asarray(camera.rays, np.float32)
        self._offset = np.asarray(camera.offset, np.float32)

    def init(self, model, qpos):
        """Batched data at rest with the given qpos [B, nq], kinematics done."""
        import jax
        import jax.numpy as jnp
        from mujoco import mjx

        def one(m, q):
            d = mjx.make_data(m)
            return mjx.forward(m, d.replace(qpos=q))
        with physics_precision():
            return jax.vmap(one, in_axes=(self.model_axes, 0))(model, jnp.asarray(qpos, jnp.float32))

    def step(self, model, data, ctrl, nsub: int):
        """Hold ctrl [B, nu] for nsub physics steps."""
        import jax
        from mujoco import mjx

        def one(m, d, u):
            d = d.replace(ctrl=u)
            return jax.lax.fori_loop(0, nsub, lambda _, x: mjx.step(m, x), d)
        with physics_precision():
            return jax.vmap(one, in_axes=(self.model_axes, 0, 0))(model, data, ctrl)

    def qpos(self, data):
        return data.qpos

    def qvel(self, data):
        return data.qvel

    def cast(self, model, data):
        """Camera rays for the whole batch: geom ids [B, R] (-1: none) and distances [B, R]."""
        import jax
        import jax.numpy as jnp
        from mujoco import mjx
        cam = self.camera
        rays, offset = jnp.asarray(self._rays), jnp.asarray(self._offset)

        def one(m, d):
            p, r = d.xpos[cam.body], d.xmat[cam.body]
            origin = p + r @ offset
            dirs = rays @ r.T
            dist, gid = jax.vmap(lambda v: mjx.ray(m, d, origin, v, cam.geomgroup, True, cam.body))(dirs)
            return gid, jnp.where(gid < 0, cam.range, jnp.minimum(dist, cam.range))
        with physics_precision():
            return jax.vmap(one, in_axes=(self.model_axes, 0))(model, data)


class CPhysics:
    """The C engine: per-instance MjModels, states as a [B, nstate] numpy array, threads for the
    batch (``mujoco.rollout``)."""

    def __init__(self, model: mujoco.MjModel, fields: dict, camera: Camera, nthread: int | None = None):
        from mujoco import rollout
        self.mj_model = model
        self.batch = len(next(iter(fields.values())))
        self.models = []
        for b in range(self.batch):
            m = copy.deepcopy(model)
            for k, v in fields.items():
                getattr(m, k)[:] = v[b]
            self.models.append(m)
        self.nthread = nthread or max(1, min(os.cpu_count() or 1, 8))
        self._datas = [mujoco.MjData(model) for _ in range(self.nthread)]
        self._scratch = mujoco.MjData(model)
        # on the calling thread: a few instances, or one engine thread, don't pay for a pool (a pool
        # of one thread costs about a tenth of each step in hand-offs)
        self._inline = rollout.Rollout(nthread=0)
        self._rollout = rollout.Rollout(nthread=self.nthread) if self.nthread > 1 else self._inline
        self.nstate = mujoco.mj_stateSize(model, _STATE)
        self.camera = camera
        self._geomgroup = np.array(camera.geomgroup, np.uint8)
        self._scenes: dict = {}  # instance -> its RayScene or None, made at its first cast
        self._ray_work = [{} for _ in range(self.nthread)]  # each cast thread's small models

    def close(self):
        self._inline.close()
        if self._rollout is not self._inline:
            self._rollout.close()
        if getattr(self, "_threads", None) is not None:
            self._threads.shutdown()

    def init(self, qpos: np.ndarray) -> np.ndarray:
        state = np.zeros((self.batch, self.nstate))
        for b, m in enumerate(self.models):
            d = self._scratch
            mujoco.mj_resetData(m, d)
            d.qpos[:] = qpos[b]
            mujoco.mj_forward(m, d)
            mujoco.mj_getState(m, d, state[b], _STATE)
        return state

    def step(self, state: np.ndarray, ctrl: np.ndarray, nsub: int, active: np.ndarray | None = None):
        """Hold ctrl [B, nu] for nsub steps; instances where active is False are not stepped."""
        idx = np.arange(self.batch) if active is None else np.flatnonzero(active)
        if len(idx) == 0:
            return state
        models = [self.models[i] for i in idx]
        control = np.ascontiguousarray(np.repeat(np.asarray(ctrl, np.float64)[idx, None, :], nsub, axis=1))
        out = np.empty((len(idx), nsub, self.nstate))
        sens = np.empty((len(idx), nsub, self.mj_model.nsensordata))
        # shapes and dtypes are this method's own: the wrapper's per-model checks cost more than the steps
        pool, datas = (self._inline, self._datas[:1]) if len(idx) <= 4 * self.nthread else (self._rollout, self._datas)
        pool.rollout(models, datas, np.ascontiguousarray(state[idx]), control, skip_checks=True,
                     nstep=nsub, state=out, sensordata=sens)
        # The C engine resets an instance whose accelerations blow up (time restarts at 0); mark
        # it as non-finite so the rollout engine fails that instance instead of teleporting it.
        expected = state[idx, 0] + nsub * self.mj_model.opt.timestep
        blown = ~(out[:, -1, 0] > expected - 0.5 * self.mj_model.opt.timestep)
        state = state.copy()
        state[idx] = out[:, -1]
        state[idx[blown]] = np.nan
        return state

    def qpos(self, state):
        return state[:, 1:1 + self.mj_model.nq]  # the full-physics state starts with time

    def qvel(self, state):
        nq = self.mj_model.nq
        return state[:, 1 + nq:1 + nq + self.mj_model.nv]

    def cast(self, state, active: np.ndarray | None = None):
        """The camera's rays for every active instance: geom ids [B, R] and distances [B, R], the
        instances split over the rollout's threads (MuJoCo releases the GIL while it casts)."""
        cam = self.camera
        nray = len(cam.rays)
        gid = np.full((self.batch, nray), -1, np.int32)
        dist = np.full((self.batch, nray), cam.range)
        todo = np.arange(self.batch) if active is None else np.flatnonzero(active)

        def work(k):
            d = self._datas[k]  # the rollout's per-thread data, idle between steps
            for b in todo[k::self.nthread]:
                mujoco.mj_setState(self.models[b], d, state[b], _STATE)
                mujoco.mj_kinematics(self.models[b], d)
                r = d.xmat[cam.body].reshape(3, 3)
                origin = d.xpos[cam.body] + r @ cam.offset
                vec = np.ascontiguousarray((cam.rays @ r.T).reshape(-1))
                g, dd = gid[b], np.empty(nray)
                scene = self._ray_scene(b, d)
                if scene is not None and origin[2] >= 0:  # the same hits, fewer geoms visited
                    scene.cast(self._ray_work[k], origin, vec, self._geomgroup, nray, cam.range, g, dd)
                else:
                    mujoco.mj_multiRay(self.models[b], d, origin, vec, self._geomgroup, 1, cam.body, g, dd,
                                       None, nray, cam.range)
                dist[b] = np.where(g < 0, cam.range, np.minimum(dd, cam.range))
        if self.nthread == 1 or len(todo) < 2:
            for k in range(self.nthread):
                work(k)
        else:
            list(self._pool().map(work, range(self.nthread)))
        return gid, dist

    def _ray_scene(self, b: int, d):
        """Instance b's RayScene (envs_mjx.ray_scene), made at its first cast from d (its kinematics
        just run): None where its full model is cast against."""
        if b not in self._scenes:
            self._scenes[b] = ray_scene(self.models[b], d, self.camera.body, self.camera.geomgroup, self.camera.range)
        return self._scenes[b]

    def _pool(self):
        if getattr(self, "_threads", None) is None:
            from concurrent.futures import ThreadPoolExecutor
            self._threads = ThreadPoolExecutor(self.nthread, thread_name_prefix="cast")
        return self._threads
