"""Rendered frames inside a segment, for an executor that asks for them (``executor.vision``).

A world's segment names its render cameras by observation key ({"image": camera factory, ...});
an executor whose ``vision`` (executors.base.Vision) asks for some of them gets lit RGB uint8
[B, H, W, 3] of each at every executor tick from envs_mjx.render's tracer: inside the jitted
``lax.scan`` on ``mjx`` (``render_jax``), and on the C engine's kinematics on ``mujoco``
(``render_c``: only the active instances are traced). The renderers (the scene's static
description: geom types, materials, lights, rays) are built once per compiled program; the
per-instance looks (sizes, colours of a layout) are built per batch on the host and passed as an
argument, so another batch of instances or another harness revision never recompiles.

An executor without ``vision`` gets no images and the segment renders none: nothing is traced,
nothing is built (``wants_images``).
"""

from __future__ import annotations

import numpy as np

LOOK_FIELDS = ("geom_size", "geom_rgba")


def wants_images(executor):
    """The executor's Vision, or None."""
    return getattr(executor, "vision", None)


def vision_key(executor) -> tuple:
    v = wants_images(executor)
    return () if v is None else (tuple(v.cameras), v.width, v.height)


def renderers(env, executor, cameras: dict) -> dict:
    """{observation key: Renderer} for the executor's cameras ({} without vision). ``cameras``:
    the world's {key: (env, (width, height)) -> RenderCamera}."""
    v = wants_images(executor)
    if v is None:
        return {}
    from envs_mjx import render as R
    unknown = [c for c in v.cameras if c not in cameras]
    if unknown:
        raise ValueError(f"executor {executor.name!r} asks for cameras {unknown}; this world renders "
                         f"{', '.join(cameras)}")
    return {c: R.Renderer(env.model, cameras[c](env, (v.width, v.height))) for c in v.cameras}


def looks(env, rends: dict) -> dict:
    """Per-instance looks of this batch for each renderer (host, numpy; an argument of the program)."""
    if not rends:
        return {}
    if env.config.backend == "mujoco":
        fields = {k: np.stack([getattr(m, k) for m in env.physics.models]) for k in LOOK_FIELDS}
    else:
        model = env.physics.model
        fields = {k: np.broadcast_to(np.asarray(getattr(model, k)), (env.batch, *getattr(env.model, k).shape))
                  for k in LOOK_FIELDS}
    return {c: r.looks(env.batch, fields) for c, r in rends.items()}


def render_jax(rends: dict, lks: dict, data) -> dict | None:
    """Inside an MJX program: {key: rgb uint8 [B, H, W, 3]} of a batched mjx.Data (None without vision)."""
    if not rends:
        return None
    return {c: r.render_mjx(lks[c], data).rgb for c, r in rends.items()}


def host_programs(rends: dict, traces: dict) -> dict:
    """The C engine's jitted tracers, {key: program} in the renderers' order (built once per
    compiled program; each counts its traces in ``traces``)."""
    import jax

    def program(r):
        def render(lk, gx, gm, bx, bm, active):
            traces["count"] += 1
            return r.render(lk, gx, gm, bx, bm, active).rgb
        return jax.jit(render)
    return {c: program(r) for c, r in rends.items()}


def render_c(rends: dict, fns: dict, lks: dict, physics, state, active) -> dict | None:
    """On a CPU host: {key: rgb uint8 [B, H, W, 3]} of a C-engine batch; inactive instances are
    not traced (their images are zeros)."""
    if not rends:
        return None
    from envs_mjx import render as R
    active = np.ones(physics.batch, bool) if active is None else np.asarray(active, bool)
    return {c: R.render_host(r, lks[c], physics, state, fn=fns[c], active=active) for c, r in rends.items()}
