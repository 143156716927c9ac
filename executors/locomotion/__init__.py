"""Locomotion: from a body-frame (vx, yaw rate) command to actuator controls, pure JAX.

- ``base`` body: velocity servos on world-frame x / y / yaw joints, so the command is rotated by
  the current yaw.
- ``go2`` body: the learned PPO policy shipped in ``executors/locomotion/params``
  (``executors.locomotion.policy.Go2Policy``: 12 joint-position targets at 50 Hz from qpos/qvel and
  the command). ``go2-stance`` holds the Menagerie home pose instead (the robot stands and never
  walks: for throughput work); a path to another ``.msgpack`` policy file loads that policy.
"""

from __future__ import annotations

from pathlib import Path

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


LOCOMOTION = {"base": ("base-servo",), "go2": ("go2-ppo", "go2-stance")}  # first: the body's default


def for_body(body: str, model, locomotion: str = ""):
    """The locomotion layer of a body; ``locomotion`` "" picks the body's default (LOCOMOTION)."""
    if body not in LOCOMOTION:
        raise ValueError(f"unknown body {body!r}; known: {', '.join(LOCOMOTION)}")
    name = locomotion or LOCOMOTION[body][0]
    if body == "base":
        if name != "base-servo":
            raise ValueError(f"body 'base' has only the base-servo locomotion, not {name!r}")
        return BaseServo()
    if name == "go2-stance":
        return Go2Stance(model.key("home").ctrl)
    from executors.locomotion.policy import DEFAULT_PARAMS, Go2Policy
    if name == "go2-ppo":
        return Go2Policy(DEFAULT_PARAMS)
    if Path(name).suffix == ".msgpack" and Path(name).is_file():
        return Go2Policy(Path(name))
    raise ValueError(f"unknown go2 locomotion {name!r}; known: go2-ppo (the shipped policy), go2-stance, "
                     "or a path to a policy .msgpack file (with its .json sidecar)")
