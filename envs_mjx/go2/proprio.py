"""The Go2's proprioceptive observation from qpos / qvel alone: pure JAX, any leading batch shape,
no brax. The joystick task (envs_mjx.go2.joystick) trains on it and the shipped policy
(executors.locomotion.policy) reads it inside the rollout segment on both backends."""

from __future__ import annotations

import jax.numpy as jnp

# Layout of the policy observation ("state"), in order; sizes per block.
OBS_BLOCKS = (("command", 3), ("linvel", 3), ("gyro", 3), ("gravity", 3), ("joint_pos", 12),
              ("joint_vel", 12))
# The critic's extra inputs: last action 12, foot heights 4, foot contacts 4, actuator forces 12,
# trunk height 1, foot air times 4.
PRIVILEGED_EXTRA = 37


def quat_rotate_inverse(quat, v):
    """Rotate world vectors v [..., 3] into the frame of unit quaternions quat [..., 4] (w, x, y, z)."""
    w, xyz = quat[..., :1], quat[..., 1:]
    t = 2.0 * jnp.cross(xyz, v)
    return v - w * t + jnp.cross(xyz, t)


def base_state(qpos, qvel):
    """Body-frame linear velocity, angular velocity (the free joint's qvel[3:6] is already in the
    body frame: a gyro without the sensor) and projected gravity, each [..., 3]."""
    quat = qpos[..., 3:7]
    linvel = quat_rotate_inverse(quat, qvel[..., 0:3])
    gravity = quat_rotate_inverse(quat, jnp.broadcast_to(jnp.array([0.0, 0.0, -1.0]), quat.shape[:-1] + (3,)))
    return linvel, qvel[..., 3:6], gravity


def policy_obs(qpos, qvel, command, home_qpos, last_action=None):
    """The policy's observation [..., 36] (+12 with last_action), blocks as OBS_BLOCKS."""
    linvel, gyro, gravity = base_state(qpos, qvel)
    parts = [command, linvel, gyro, gravity, qpos[..., 7:] - home_qpos[7:], qvel[..., 6:]]
    if last_action is not None:
        parts.append(last_action)
    return jnp.concatenate(parts, axis=-1)
