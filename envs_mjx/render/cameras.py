"""Render cameras: a body, a pose on it, a field of view and an image size; the worlds' cameras.

A camera's frame has x forward, y left, z up; ``rot``'s columns are those axes in the body's frame.
Pixels are row-major from the top-left, square (the vertical field of view follows from the
horizontal one and the aspect ratio).

The worlds' cameras, placed as the anchors place theirs:
- ``go2_head``: the Go2's front head camera (NaVILA's observation frames), the pose and field of
  view of the navigation world's ray-cast camera.
- ``panda_agentview``: LIBERO's agent view (robosuite's ``agentview``): in front of the table
  facing the robot, looking down on the workspace, so the arm, the table and the objects are in
  frame. (The stand-ins' low-resolution ray-cast keeps its own viewpoint.)
- ``panda_wrist``: the eye-in-hand camera on the hand, looking along the fingers, 75 degrees.

Defaults: 224 x 224 for a VLA, 320 x 240 for the reasoner's frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

VLA_SIZE = (224, 224)
REASONER_SIZE = (320, 240)
MAX_SIZE = 1024


@dataclass(frozen=True)
class RenderCamera:
    body: int
    offset: tuple  # [3] in the body frame
    rot: tuple  # 3 x 3 (nested tuples): the camera's forward / left / up axes as columns
    hfov_deg: float
    width: int
    height: int
    far: float = 20.0  # m: nothing is drawn beyond, depth reads this where nothing is hit
    geomgroup: tuple = (1, 1, 1, 1, 1, 1)
    mesh_groups: tuple = (2,)  # groups whose meshes get stand-ins (see scene.build_scene)
    exclude_body: bool = True  # leave out the camera body's own geoms

    def __post_init__(self):
        for name in ("width", "height"):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and 1 <= v <= MAX_SIZE):
                raise ValueError(f"camera {name}={v!r}: give an integer from 1 to {MAX_SIZE}")
        if not 1.0 <= self.hfov_deg < 179.0:
            raise ValueError(f"camera hfov_deg={self.hfov_deg!r}: give degrees between 1 and 179")

    def with_size(self, width: int, height: int) -> "RenderCamera":
        from dataclasses import replace
        return replace(self, width=int(width), height=int(height))

    def rays(self, pad_w: int | None = None, pad_h: int | None = None) -> np.ndarray:
        """Unit directions [H', W', 3] in the camera frame over a (padded) pixel grid."""
        w, h = self.width, self.height
        hf = math.tan(math.radians(self.hfov_deg) / 2)
        vf = hf * h / w
        u = (np.arange(pad_w or w) + 0.5) / w * 2 - 1
        v = (np.arange(pad_h or h) + 0.5) / h * 2 - 1
        U, V = np.meshgrid(u, v)
        d = np.stack([np.ones_like(U), -U * hf, -V * vf], -1)
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def intrinsics(self) -> tuple[float, float, float, float]:
        """(fx, fy, cx, cy) in pixels: a point at camera-frame (x fwd, y left, z up) projects to
        column cx - fx * y / x, row cy - fy * z / x."""
        f = self.width / 2 / math.tan(math.radians(self.hfov_deg) / 2)
        return f, f, self.width / 2, self.height / 2


def _rot(m) -> tuple:
    return tuple(tuple(float(x) for x in row) for row in np.asarray(m))


def look_rot(forward, up=(0.0, 0.0, 1.0)) -> tuple:
    """Camera axes (columns) looking along ``forward`` with image up as near ``up`` as possible."""
    f = np.asarray(forward, float)
    f /= np.linalg.norm(f)
    left = np.cross(np.asarray(up, float), f)
    left /= np.linalg.norm(left)
    return _rot(np.stack([f, left, np.cross(f, left)], 1))


def go2_head(body: str = "base", size=VLA_SIZE) -> RenderCamera:
    from envs_mjx.go2 import constants as C
    from envs_mjx.go2 import world
    model, slots = world.build_model(body)
    p = math.radians(C.CAMERA_PITCH_DEG)
    pitch = np.array([[math.cos(p), 0, -math.sin(p)], [0, 1, 0], [math.sin(p), 0, math.cos(p)]])
    return RenderCamera(slots.trunk_body, tuple(world.CAMERA_OFFSET.tolist()), _rot(pitch), C.CAMERA_HFOV_DEG,
                        size[0], size[1], far=C.CAMERA_RANGE, geomgroup=world.SCENE_GEOMGROUP)


# LIBERO's agent view: in front of the table, facing the robot, looking down on the workspace.
# robosuite's camera is 1.06 m in front of the base, 45 degrees down; this scene's robot stands
# at table height and its objects spread 0.3-0.8 m out, so the camera sits a little higher and
# further back for the arm, the table and the cabinet to be in frame.
AGENTVIEW_POS = (1.35, 0.0, 0.95)
AGENTVIEW_TARGET = (0.30, 0.0, 0.22)
AGENTVIEW_HFOV_DEG = 55.0
# What a VLA camera sees of the Panda scene: the table (0), the scene (1), the arm's visual meshes
# (2, through stand-ins) and the floor (4); not the collision primitives (3) that double them.
PANDA_GEOMGROUP = (1, 1, 1, 0, 1, 0)


def panda_agentview(size=VLA_SIZE) -> RenderCamera:
    fwd = np.subtract(AGENTVIEW_TARGET, AGENTVIEW_POS)
    return RenderCamera(0, AGENTVIEW_POS, look_rot(fwd), AGENTVIEW_HFOV_DEG, size[0], size[1], far=6.0,
                        geomgroup=PANDA_GEOMGROUP)


def panda_wrist(size=VLA_SIZE) -> RenderCamera:
    from envs_mjx.panda import constants as C
    from envs_mjx.panda import world
    _, slots = world.build_model()
    return RenderCamera(slots.hand_body, tuple(world.WRIST_OFFSET.tolist()), _rot(world.WRIST_FRAME),
                        C.WRIST_HFOV_DEG, size[0], size[1], far=4.0, geomgroup=PANDA_GEOMGROUP)


CAMERAS = {"go2_head": go2_head, "panda_agentview": panda_agentview, "panda_wrist": panda_wrist}
