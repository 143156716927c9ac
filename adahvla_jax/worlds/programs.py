"""Machinery every world's segment programs share: the trace counter the compile-count tests read,
the program cache, the MJX boundary-frame and initial-state programs, where MJX arrays live (one
device, or the batch sharded over several), and the C-engine first carry."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from adahvla_jax.sharding import local_mesh, shard
from adahvla_jax.worlds.vision import looks
from adahvla_jax.worlds.executor_io import place_params
from executors.base import Context

TRACES = {"count": 0}  # incremented only while JAX traces a segment program
_PROGRAMS: dict = {}


def first_tick_only(ctx: Context, t) -> Context:
    """The context's one-off flags (refresh, new query) hold for the segment's first tick only."""
    return ctx.replace(refresh=ctx.refresh & (t == 0), new_query=ctx.new_query & (t == 0))


def live_context(ctx: Context, active) -> Context:
    """The context with ``live`` set: which instances run this segment (executors.base.Context)."""
    return ctx.replace(live=np.asarray(active, bool))


def frame_and_init_programs(env):
    """The jitted boundary-frame and initial-state programs every MJX segment needs."""
    def frame(model, seg_table, data):
        TRACES["count"] += 1
        return env.frames_jax(model, data, seg_table)

    def init(model, qpos):
        TRACES["count"] += 1
        return env.physics.init(model, qpos)
    return jax.jit(frame), jax.jit(init)


class Programs(tuple):
    """A cache entry: the compiled programs (jitted functions, in the builder's order) and the
    renderers they close over ({observation key: Renderer}; empty for an executor without vision)."""

    def __new__(cls, programs, renderers=None):
        out = super().__new__(cls, programs)
        out.renderers = renderers or {}
        return out


def cached(build, keyfn, env, executor, loco):
    key = keyfn(env, executor, loco)
    if key not in _PROGRAMS:
        _PROGRAMS[key] = build(env, executor, loco)
    return _PROGRAMS[key]


class MjxPlacement:
    """Where an MJX segment's arrays live: on several local devices the batch is sharded over
    them (adahvla_jax.sharding), else everything is committed to the one device. A world's MJX
    segment builds (or reuses) its program for (env, executor, driver) here and places the model,
    the segmentation table, the executor's weights and its cameras' looks (adahvla_jax.worlds.vision).
    ``build`` returns Programs((segment, frame, init), renderers)."""

    def __init__(self, env, executor, driver, build, keyfn):
        self.env, self.executor = env, executor
        progs = cached(build, keyfn, env, executor, driver)
        self._run, self._frame, self._init = progs
        self._rends = progs.renderers
        self.place_model()
        self.params = place_params(executor, self.mesh)

    def init(self, seed):
        data = self._init(self.model, self._shard(jnp.asarray(self.env.qpos0, jnp.float32)))
        es = self._shard(self.executor.init(self.env.batch, seed))
        return data, es, self._frame(self.model, self.seg_table, data)

    def place_model(self):
        self.mesh = local_mesh(self.env.batch)
        self.model = self._place(self.env.physics.model, self.env.physics.model_axes)
        self.seg_table = self._place(jnp.asarray(self.env.seg_table, jnp.int16))
        self.looks = self._place(looks(self.env, self._rends))  # {} unless the executor asks for images

    def _place(self, tree, axes=None):
        if self.mesh is None:
            return jax.device_put(tree, jax.local_devices()[0])
        return shard(tree, self.mesh, self.env.batch, axes)

    def _shard(self, tree):
        if self.mesh is None:  # committed like the outputs, so the second call reuses the first's program
            return jax.device_put(tree, jax.local_devices()[0])
        return shard(tree, self.mesh, self.env.batch)


def c_init(env, executor, seed):
    """A C-engine segment's first carry: physics state, executor state, boundary frame."""
    state = env.init()
    return state, executor.init(env.batch, seed), env.frames_host(state)
