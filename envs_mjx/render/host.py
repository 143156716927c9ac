"""The C engine's side: the kinematics the tracer needs, from a batch of full-physics states.

On a CPU host the C engine's states go through ``mj_kinematics`` per instance (microseconds) and
the same JAX tracer, jitted on the CPU, draws them; so both backends' frames come from one
implementation and agree to the float rounding of their kinematics.
"""

from __future__ import annotations

import mujoco
import numpy as np

_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS


def kinematics(models, state: np.ndarray, body: int, data: mujoco.MjData | None = None, active=None,
               spec=_STATE):
    """(geom_xpos [B, ngeom, 3], geom_xmat [B, ngeom, 9], xpos [B, 3], xmat [B, 9]) float32 of
    each instance's model (``CPhysics.models``) at its full-physics state row [B, nstate] (or the
    state ``spec`` names, e.g. ``mjSTATE_QPOS`` for qpos rows [B, nq]); where ``active`` [B] is
    False, identity poses at the origin (nothing computed)."""
    models = list(models)
    b, ng = len(models), models[0].ngeom
    d = data or mujoco.MjData(models[0])
    gx, gm = np.zeros((b, ng, 3), np.float32), np.tile(np.eye(3, dtype=np.float32).reshape(9), (b, ng, 1))
    bx, bm = np.zeros((b, 3), np.float32), np.tile(np.eye(3, dtype=np.float32).reshape(9), (b, 1))
    for i, m in enumerate(models):
        if active is not None and not active[i]:
            continue
        mujoco.mj_setState(m, d, np.asarray(state[i], np.float64), spec)
        mujoco.mj_kinematics(m, d)
        gx[i], gm[i], bx[i], bm[i] = d.geom_xpos, d.geom_xmat, d.xpos[body], d.xmat[body]
    return gx, gm, bx, bm


def render_host(renderer, looks, physics, state: np.ndarray, fn=None, active=None):
    """Frames of a C-engine batch (``physics``: a CPhysics). ``fn``: the caller's jitted
    ``renderer.render`` (jit it once per batch shape); default: traced eagerly. ``active`` [B]
    bool: draw only those instances (zeros elsewhere; ``fn`` then takes it as a sixth argument)."""
    args = kinematics(physics.models, state, renderer.camera.body, physics._scratch, active)
    if active is None:
        return (fn or renderer.render)(looks, *args)
    return (fn or renderer.render)(looks, *args, np.asarray(active, bool))
