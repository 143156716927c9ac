"""A batch of navigation instances on one physics backend: the world below the decision boundary.

``NavBatch`` compiles the scene once for its body mode, writes each instance's layout into the
batched model fields, and turns camera ray hits into segmentation / depth (pure JAX on `mjx`,
numpy on `mujoco`) and, at decision boundaries only, RGB for the harness and the evidence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from envs_mjx.go2 import constants as C
from envs_mjx.go2 import world
from envs_mjx.physics import Camera, CPhysics, MjxPhysics, check_backend


@dataclass(frozen=True)
class EnvConfig:
    suite: str = "navila-lh"
    body: str = "base"  # base | go2
    backend: str = "mujoco"  # mjx | mujoco
    width: int = 40
    height: int = 30
    nthread: int = 0  # C engine threads; 0 = one per core


class NavBatch:
    def __init__(self, config: EnvConfig, instances: list[dict], layouts: dict[str, dict]):
        check_backend(config.backend)
        self.config = config
        self.instances = instances
        self.model, self.slots = world.build_model(config.body)
        per = [world.layout_arrays(self.model, self.slots, layouts[i["layout"]]) for i in instances]
        fields = {k: np.stack([p[0][k] for p in per]) for k in world.LAYOUT_FIELDS}
        self.seg_table = np.stack([p[1] for p in per])  # [B, ngeom]
        self.rgb_table = fields["geom_rgba"][:, :, :3].astype(np.float32)  # [B, ngeom, 3]
        self.camera = Camera(self.slots.trunk_body, world.CAMERA_OFFSET,
                             world.camera_rays(config.width, config.height), world.SCENE_GEOMGROUP,
                             C.CAMERA_RANGE)
        qpos0 = np.stack([world.initial_qpos(self.model, config.body, i["start"]) for i in instances])
        if config.backend == "mjx":
            self.physics = MjxPhysics(self.model, fields, self.camera)
        else:
            self.physics = CPhysics(self.model, fields, self.camera, nthread=config.nthread or None)
        self.qpos0 = qpos0
        self.nsub = max(1, int(round(C.CONTROL_DT / self.model.opt.timestep)))
        self.steps_per_tick = int(round(C.TICK_S / C.CONTROL_DT))
        self.batch = len(instances)

    def init(self):
        if self.config.backend == "mjx":
            return self.physics.init(self.physics.model, self.qpos0)
        return self.physics.init(self.qpos0)

    def close(self):
        if hasattr(self.physics, "close"):
            self.physics.close()

    # ---- sensing ------------------------------------------------------------------------------
    def frames_jax(self, model, data, seg_table):
        """Pure JAX: segmentation [B, H, W] int16, depth [B, H, W], geom ids [B, H*W]."""
        import jax.numpy as jnp
        gid, dist = self.physics.cast(model, data)
        seg = jnp.where(gid >= 0, jnp.take_along_axis(seg_table, jnp.maximum(gid, 0), axis=1), C.SEG_NONE)
        shape = (gid.shape[0], self.config.height, self.config.width)
        return seg.reshape(shape).astype(jnp.int16), dist.reshape(shape).astype(jnp.float32), gid

    def frames_host(self, state, active=None):
        """The C engine's equivalent of frames_jax, in numpy."""
        gid, dist = self.physics.cast(state, active)
        seg = np.where(gid >= 0, np.take_along_axis(self.seg_table, np.maximum(gid, 0), axis=1), C.SEG_NONE)
        shape = (gid.shape[0], self.config.height, self.config.width)
        return seg.reshape(shape).astype(np.int16), dist.reshape(shape).astype(np.float32), gid

    def rgb(self, gid: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Host: a shaded RGB image [B, H, W, 3] uint8 from ray hits (flat colour, distance fog)."""
        gid = np.asarray(gid)
        col = np.take_along_axis(self.rgb_table, np.maximum(gid, 0)[..., None], axis=1)
        sky = np.array([0.62, 0.70, 0.80], np.float32)
        fog = np.exp(-np.asarray(depth).reshape(gid.shape) / 9.0)[..., None]
        img = np.where(gid[..., None] >= 0, col * (0.35 + 0.65 * fog), sky)
        h, w = self.config.height, self.config.width
        return (np.clip(img, 0, 1) * 255).astype(np.uint8).reshape(gid.shape[0], h, w, 3)

    # ---- state read-out -----------------------------------------------------------------------
    def pose2d(self, qpos) -> np.ndarray:
        """[B, 3] x, y, yaw of the trunk from qpos (numpy or JAX arrays)."""
        import jax.numpy as jnp
        q = qpos
        xp = np if isinstance(q, np.ndarray) else jnp
        if self.config.body == "base":
            yaw = xp.arctan2(xp.sin(q[:, 2]), xp.cos(q[:, 2]))
            return xp.stack([q[:, 0], q[:, 1], yaw], axis=-1)
        w, x, y, z = q[:, 3], q[:, 4], q[:, 5], q[:, 6]
        yaw = xp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return xp.stack([q[:, 0], q[:, 1], yaw], axis=-1)


def wrap_angle(a):
    return (a + math.pi) % (2 * math.pi) - math.pi
