"""A batch of navigation instances on one physics backend: the world below the decision boundary.

``NavBatch`` compiles the scene once for its body mode and writes each instance's layout into the
batched model fields; frames from the camera come from CameraBatch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs_mjx.go2 import constants as C
from envs_mjx.go2 import world
from envs_mjx.batch_base import CameraBatch
from envs_mjx.physics import Camera, CPhysics, MjxPhysics, check_backend


@dataclass(frozen=True)
class BatchConfig:
    body: str = "base"  # base | go2
    backend: str = "mujoco"  # mjx | mujoco
    width: int = 40
    height: int = 30
    nthread: int = 0  # C engine threads; 0 = one per core


class NavBatch(CameraBatch):
    SEG_NONE = C.SEG_NONE

    def __init__(self, config: BatchConfig, instances: list[dict], layouts: dict[str, dict]):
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
