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
from envs_mjx.batch_base import CameraBatch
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


class PandaBatch(CameraBatch):
    SEG_NONE = C.SEG_NONE
    SKY = np.array([0.80, 0.82, 0.85], np.float32)
    FALLOFF, AMBIENT = 4.0, 0.45

    def __init__(self, config: BatchConfig, instances: list[dict], scene: tuple | None = None):
        """scene: (MjModel, Slots) to use instead of ``world.build_model()`` (a physics variant of it)."""
        check_backend(config.backend)
        self.config = config
        self.instances = instances
        self.model, self.slots = scene or world.build_model()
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

