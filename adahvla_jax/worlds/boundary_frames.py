"""Boundary frames rendered on demand: the lit RGB a real VLM and the evidence files see.

At every decision boundary a world keeps each instance's qpos (``keep``: a host copy, [B, nq]);
``render`` draws given (instance, request id) pairs later, at any size, with the world's reasoner
camera and envs_mjx.render's tracer (the renderer of the executors' frames): the C engine's
kinematics (``mj_kinematics`` on the instance's own model, microseconds) feed the tracer, jitted on
JAX's default device (the CPU on a CPU host, the GPU next to MJX). The same code serves both
physics backends, so their reasoner frames of one state agree as their executor frames do.

Only what is asked for is drawn, once: a reasoner that asks about R_3 twice, or the evidence
and the reasoner asking for the same frame, pay for one render. The offline reasoners never ask
(they read segmentation and depth); see ``wants_rendered_frames``.
"""

from __future__ import annotations

import copy
import threading

import jax
import mujoco
import numpy as np

_PROGRAMS: dict = {}  # (scene, camera) -> (Renderer, jitted render): built once per process, for every batch
QPOS = mujoco.mjtState.mjSTATE_QPOS


def wants_rendered_frames(backend) -> tuple[int, int] | None:
    """The (width, height) of rendered frames a reasoner backend asks for (its ``frame_size``
    attribute; a real VLM), or None: the offline stand-ins judge the ray-cast they document."""
    size = getattr(backend, "frame_size", None)
    return None if size is None else (int(size[0]), int(size[1]))


def _program(env, camera):
    from envs_mjx import render as R
    key = (type(env).__name__, getattr(env.config, "body", None), env.model.ngeom, env.model.nbody, camera)
    if key not in _PROGRAMS:
        r = R.Renderer(env.model, camera)
        _PROGRAMS[key] = (r, jax.jit(r.render))
    return _PROGRAMS[key]


class BoundaryFrames:
    """One batch's boundary states and their rendered frames. ``camera``: (env, (width, height))
    -> RenderCamera (the world's reasoner camera)."""

    def __init__(self, env, camera):
        self.env, self.camera = env, camera
        self.qpos: dict[int, np.ndarray] = {}  # R -> [B, nq] float64
        self._cache: dict = {}  # (b, R, size) -> rgb uint8 [H, W, 3]
        self._looks: dict = {}
        self.wanted = True  # False: nothing of this batch will be drawn, so no state is kept (the engine says)
        self._lock = threading.Lock()  # the engine serves reasoner asks from a thread pool
        self._data = mujoco.MjData(env.model)  # every instance's model has the base model's structure
        # the CPU traces one instance after the other anyway; an accelerator draws up to 64 at once
        # (padded to a power of two: a handful of programs per size)
        self.chunk = 1 if jax.default_backend() == "cpu" else 64
        phys = env.physics
        if hasattr(phys, "models"):  # the C engine: one MjModel per instance already
            self._model = lambda b: phys.models[b]
        else:  # MJX: the instance's layout fields written into one scratch copy
            scratch = copy.deepcopy(env.model)

            def model(b):
                for k, v in phys.fields.items():
                    getattr(scratch, k)[:] = v[b]
                return scratch
            self._model = model

    def keep(self, R: int, qpos) -> None:
        """The boundary's state of every instance (host or device array [B, nq])."""
        if self.wanted:
            self.qpos[R] = np.array(jax.device_get(qpos), np.float64)

    def render(self, pairs, size: tuple[int, int]) -> list[np.ndarray]:
        """rgb uint8 [H, W, 3] of each (instance, request id) pair at (width, height)."""
        from envs_mjx.render import kinematics
        size = (int(size[0]), int(size[1]))
        with self._lock:
            todo = list(dict.fromkeys((int(b), int(R)) for b, R in pairs if (b, R, size) not in self._cache))
            if todo:
                r, fn = _program(self.env, self.camera(self.env, size))
                if size not in self._looks:
                    from adahvla_jax.worlds.vision import looks
                    self._looks[size] = looks(self.env, {"frame": r})["frame"]
            for i in range(0, len(todo), self.chunk):
                part = todo[i:i + self.chunk]
                part += part[-1:] * ((1 << (len(part) - 1).bit_length()) - len(part))
                kin = [kinematics([self._model(b)], self.qpos[R][b][None], r.camera.body, self._data, spec=QPOS)
                       for b, R in part]
                rows = np.array([b for b, _ in part])
                lk = jax.tree_util.tree_map(lambda x: x[rows], self._looks[size])
                rgb = np.asarray(fn(lk, *(np.concatenate(x) for x in zip(*kin))).rgb)
                for (b, R), img in zip(part, rgb):
                    self._cache[(b, R, size)] = img
            return [self._cache[(int(b), int(R), size)] for b, R in pairs]
