"""Fixed vocabulary and sizes of the Go2 navigation world.

Every layout is compiled into the same slot structure (N_WALLS wall slots, N_LANDMARKS landmark
slots, N_DOORWAYS doorway slots), so instances with different layouts share one model and one
compiled segment; unused slots are parked below the floor.
"""

from __future__ import annotations

import numpy as np

# Slots of the compiled scene.
N_WALLS = 28
N_LANDMARKS = 12
N_DOORWAYS = 8

# Geometry (metres).
CELL = 4.0  # a room is one grid cell
WALL_HEIGHT = 1.0
WALL_HALF_THICKNESS = 0.05
RAIL_RADIUS = 0.15  # collision capsule along a wall at trunk height (visual wall + clearance)
RAIL_HEIGHT = 0.30
DOOR_WIDTH = 1.2
MAT_HALF = (0.45, 0.30, 0.01)  # doorway floor mat, visible to the camera, never collides
POST_HALF = (0.06, 0.12, 0.45)  # door jambs in the doorway's colour (camera only)
PARK_Z = -50.0  # where unused slots wait

# Landmark classes: half-extents (x along its facing wall, y depth, z height), stop distance.
LANDMARK_CLASSES = {
    "sofa": ((0.90, 0.40, 0.40), 0.9),
    "bed": ((1.00, 0.70, 0.30), 1.0),
    "table": ((0.50, 0.50, 0.38), 0.8),
    "plant": ((0.20, 0.20, 0.55), 0.7),
    "cabinet": ((0.45, 0.25, 0.60), 0.8),
    "fridge": ((0.35, 0.35, 0.85), 0.8),
    "chair": ((0.25, 0.25, 0.45), 0.7),
    "tv stand": ((0.60, 0.25, 0.30), 0.8),
}
CLASSES = ("doorway",) + tuple(LANDMARK_CLASSES)
COLORS = {
    "red": (0.85, 0.15, 0.12),
    "green": (0.15, 0.70, 0.20),
    "blue": (0.15, 0.30, 0.90),
    "yellow": (0.95, 0.85, 0.15),
    "white": (0.95, 0.95, 0.95),
    "orange": (0.95, 0.55, 0.10),
    "purple": (0.55, 0.20, 0.70),
    "brown": (0.50, 0.32, 0.15),
}
COLOR_NAMES = tuple(COLORS)
ROOM_NAMES = ("bedroom", "kitchen", "living room", "bathroom", "office", "dining room", "study",
              "hallway")

# Semantic codes in the segmentation image.
SEG_NONE = -1
SEG_FLOOR = 0
SEG_WALL = 1
SEG_OBJECT_BASE = 16


def semantic_code(cls: str, color: str) -> int:
    """Code of a (class, colour) pair: what a perfect detector would label the pixel."""
    return SEG_OBJECT_BASE + 16 * CLASSES.index(cls) + COLOR_NAMES.index(color)


def decode_code(code: int) -> tuple[str, str] | None:
    if code < SEG_OBJECT_BASE:
        return None
    k, c = divmod(code - SEG_OBJECT_BASE, 16)
    return CLASSES[k], COLOR_NAMES[c]


FLOOR_RGB = np.array([0.55, 0.55, 0.52])
WALL_RGB = np.array([0.80, 0.76, 0.68])

# Control and camera.
CONTROL_DT = 0.02  # 50 Hz: locomotion / velocity-servo command rate
TICK_S = 0.5  # executor period: every NaVILA action lasts a multiple of 0.5 s
TICKS_PER_DECISION = 3  # a harness decision boundary every 1.5 s
CAMERA_HEIGHT = 0.35  # above the floor
CAMERA_FORWARD = 0.30  # ahead of the trunk centre
CAMERA_PITCH_DEG = -12.0
CAMERA_HFOV_DEG = 90.0
CAMERA_RANGE = 12.0
BASE_HEIGHT = 0.30  # trunk height of the `base` body
