"""A batch of Panda instances on one physics backend, with the navigation world's camera interface.

``PandaBatch`` compiles the scene once, writes each instance's fields into the batched model
(MJX) or per-instance models (C engine), and turns camera ray hits into segmentation / depth
(pure JAX on `mjx`, numpy on `mujoco`) and RGB on the host. It stops there: no executor, no
rollout loop (those live above the world).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs_mjx.panda import constants as C
from envs_mjx.panda import world
from envs_mjx.panda.predicates import GoalTables, compile_goals
from envs_mjx.physics import Camera, CPhysics, MjxPhysics, check_backend

CAMERAS = ("agentview", "wrist")


@dataclass(frozen=True)
class BatchConfig:
    backend: str = "mujoco"  # mjx | mujoco
    camera: str = "agentview"  # agentview | wrist
    width: int = 32
    height: int = 24
    nthread: int = 0  # C engine threads; 0 = one per core


def make_camera(slots: world.Slots, name: str, width: int, height: int) -> Camera:
    if name == "agentview":
        return Camera(slots.agentview_body, np.zeros(3), world.camera_rays(width, height, C.AGENTVIEW_HFOV_DEG),
                      world.SCENE_GEOMGROUP, C.CAMERA_RANGE)
    if name == "wrist":
        return Camera(slots.hand_body, world.WRIST_OFFSET,
                      world.camera_rays(width, height, C.WRIST_HFOV_DEG, world.WRIST_FRAME),
                      world.SCENE_GEOMGROUP, C.CAMERA_RANGE)
    raise ValueError(f"unknown camera {name!r}; known: {', '.join(CAMERAS)}")


class PandaBatch:
    def __init__(self, config: BatchConfig, instances: list[dict]):
        check_backend(config.backend)
        self.config = config
        self.instances = instances
        self.model, self.slots = world.build_model()
        per = [world.instance_arrays(self.model, self.slots, i) for i in instances]
        fields = {k: np.stack([p[0][k] for p in per]) for k in world.LAYOUT_FIELDS}
        self.seg_table = np.stack([p[1] for p in per])  # [B, ngeom]
        self.rgb_table = fields["geom_rgba"][:, :, :3].astype(np.float32)  # [B, ngeom, 3]
        self.qpos0 = np.stack([p[2] for p in per])  # [B, nq]
        self.goals: GoalTables = GoalTables.stack([compile_goals(i) for i in instances])
        self.camera = make_camera(self.slots, config.camera, config.width, config.height)
        if config.backend == "mjx":
            self.physics = MjxPhysics(self.model, fields, self.camera)
        else:
            self.physics = CPhysics(self.model, fields, self.camera, nthread=config.nthread or None)
        self.nsub = max(1, int(round(C.CONTROL_DT / self.model.opt.timestep)))
        self.batch = len(instances)
        self.home_ctrl = np.tile(world.HOME_CTRL, (self.batch, 1))

    def init(self):
        if self.config.backend == "mjx":
            return self.physics.init(self.physics.model, self.qpos0)
        return self.physics.init(self.qpos0)

    def close(self):
        if hasattr(self.physics, "close"):
            self.physics.close()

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
        """Host: a shaded RGB image [B, H, W, 3] uint8 from ray hits (flat colour, depth shading)."""
        gid = np.asarray(gid)
        col = np.take_along_axis(self.rgb_table, np.maximum(gid, 0)[..., None], axis=1)
        sky = np.array([0.80, 0.82, 0.85], np.float32)
        shade = np.exp(-np.asarray(depth).reshape(gid.shape) / 4.0)[..., None]
        img = np.where(gid[..., None] >= 0, col * (0.45 + 0.55 * shade), sky)
        h, w = self.config.height, self.config.width
        return (np.clip(img, 0, 1) * 255).astype(np.uint8).reshape(gid.shape[0], h, w, 3)
