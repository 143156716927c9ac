"""Locomotion: from a body-frame (vx, yaw rate) command to actuator controls, pure JAX.

- ``base`` body: velocity servos on world-frame x / y / yaw joints, so the command is rotated by
  the current yaw.
- ``go2`` body: until the learned policy ships, a PD stance that holds the Menagerie home pose
  (the robot stands; it does not walk). Enough for throughput work, not for navigation.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np


class BaseServo:
    name = "base-servo"

    def ctrl(self, cmd, qpos, qvel):
        yaw = qpos[:, 2]
        v, w = cmd[:, 0], cmd[:, 1]
        return jnp.stack([v * jnp.cos(yaw), v * jnp.sin(yaw), w], axis=-1)


class Go2Stance:
    name = "go2-stance"
    open_loop = True  # its controls ignore the state: the C engine may hold them for a whole tick

    def __init__(self, home_ctrl: np.ndarray):
        self.home = jnp.asarray(home_ctrl, jnp.float32)

    def ctrl(self, cmd, qpos, qvel):
        return jnp.broadcast_to(self.home, (cmd.shape[0], self.home.shape[0]))


def for_body(body: str, model) -> BaseServo | Go2Stance:
    if body == "base":
        return BaseServo()
    if body == "go2":
        return Go2Stance(model.key("home").ctrl)
    raise ValueError(f"unknown body {body!r}; known: base, go2")
