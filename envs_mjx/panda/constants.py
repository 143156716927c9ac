"""Fixed vocabulary and sizes of the Panda table-top world.

Every instance is compiled into the same slot structure: typed object slots (a slot's geom type
is fixed because MJX picks collision functions per type pair at trace time), three containers and
one cabinet. What differs per instance (which fruit or block fills a slot, its colour and size,
where containers stand, initial poses) is model data or qpos, so one compiled program serves all.
"""

from __future__ import annotations

import math

# Timing: 20 Hz control, VLA-Arena's 600-step horizon.
TIMESTEP = 0.005
CONTROL_DT = 0.05
MAX_STEPS = 600
# Decision boundaries every DECISION_STEPS control steps (1 s, so at most 30 decisions); the
# agent-view frame the executor sees is refreshed every TICK_STEPS control steps (4 Hz).
DECISION_STEPS = 20
TICK_STEPS = 5

# Object slots: (slot name, geom type). Box sizes are fixed per slot (MJX turns boxes into convex
# meshes at put_model time, freezing their size); sphere/capsule sizes are per instance.
OBJECT_SLOTS = (("sphere0", "sphere"), ("sphere1", "sphere"), ("capsule0", "capsule"),
                ("capsule1", "capsule"), ("block0", "box"), ("block1", "box"))
N_OBJECTS = len(OBJECT_SLOTS)
BLOCK_HALF = 0.022
OBJECT_MASS = 0.08
OBJECT_SPIN_DAMPING = 0.002  # N·m·s/rad on each object's rotational dofs (world.py)

# Catalogue: name -> (geom type, size [r] or [r, half-length], rgb). Blocks: colour names.
FRUIT = {
    "apple": ("sphere", (0.034,), (0.80, 0.10, 0.10)),
    "orange": ("sphere", (0.033,), (1.00, 0.55, 0.05)),
    "peach": ("sphere", (0.031,), (1.00, 0.70, 0.55)),
    "lemon": ("sphere", (0.028,), (0.95, 0.90, 0.15)),
    "egg": ("capsule", (0.021, 0.010), (0.96, 0.94, 0.88)),
    "mango": ("capsule", (0.028, 0.018), (0.95, 0.65, 0.10)),
    "banana": ("capsule", (0.018, 0.055), (0.98, 0.86, 0.20)),
    "cucumber": ("capsule", (0.020, 0.050), (0.15, 0.55, 0.15)),
}
BLOCK_COLORS = {"red": (0.85, 0.12, 0.12), "blue": (0.15, 0.30, 0.85), "green": (0.15, 0.70, 0.25),
                "yellow": (0.95, 0.85, 0.10), "purple": (0.55, 0.20, 0.70)}

# Containers (static bodies; their position is per instance through body_pos).
# name -> (inner half-extent xy, floor thickness, wall height, wall thickness, rgb); plate: no walls.
CONTAINERS = {
    "plate": (0.075, 0.006, 0.0, 0.0, (0.92, 0.92, 0.95)),
    "bowl": (0.065, 0.008, 0.035, 0.006, (0.30, 0.55, 0.75)),
    "box": (0.075, 0.008, 0.065, 0.008, (0.60, 0.45, 0.30)),
}
CONTAINER_NAMES = tuple(CONTAINERS)

# Cabinet with one drawer, fixed on the table; the drawer slides along -x (towards the robot).
CABINET_POS = (0.60, -0.42, 0.0)
CABINET_HALF = (0.13, 0.14, 0.11)  # outer
CABINET_WALL = 0.01
DRAWER_INNER = (0.11, 0.12)  # inner half-extent xy
DRAWER_FLOOR_Z = 0.02  # top of the drawer floor, world frame
DRAWER_WALL_H = 0.07
DRAWER_RANGE = (0.0, 0.20)
HANDLE_RADIUS = 0.012
HANDLE_HALF_LEN = 0.05
OPEN_THRESHOLD = 0.12  # metres of slide for Open
CLOSED_THRESHOLD = 0.02  # at most this for Closed

# Table: top at z = 0; the robot base stands on it at the origin.
TABLE_HALF = (0.55, 0.70, 0.02)
TABLE_CENTER = (0.42, 0.0)
TABLE_RGB = (0.55, 0.42, 0.30)
CABINET_RGB = (0.45, 0.35, 0.55)
DRAWER_RGB = (0.70, 0.62, 0.80)
HANDLE_RGB = (0.15, 0.15, 0.15)

# Workspace where the generator puts containers and objects (reachable, clear of the cabinet).
WORK_X = (0.30, 0.72)
WORK_Y = (-0.22, 0.45)
REACH = (0.30, 0.76)

# Contact bits: (contype & conaffinity') | (contype' & conaffinity) decides a pair.
BIT_ENV, BIT_OBJECT, BIT_GRIPPER = 1, 2, 4

# Cameras (ray-cast): the agent view from behind and above the robot's base (over its shoulder:
# from the table's far side the cabinet hides its own handle and the open drawer), and the wrist.
AGENTVIEW_POS = (-0.25, 0.0, 0.95)
AGENTVIEW_TARGET = (0.55, 0.0, 0.0)
AGENTVIEW_HFOV_DEG = 60.0
WRIST_HFOV_DEG = 75.0
CAMERA_RANGE = 3.0

# Segmentation codes.
SEG_NONE, SEG_TABLE, SEG_ROBOT, SEG_CABINET, SEG_DRAWER, SEG_HANDLE = 0, 1, 2, 3, 4, 5
SEG_CONTAINER_BASE = 8  # + index in CONTAINER_NAMES
SEG_OBJECT_BASE = 16  # + index in OBJECT_VOCAB
OBJECT_VOCAB = tuple(FRUIT) + tuple(f"{c} block" for c in BLOCK_COLORS)


def object_seg(name: str) -> int:
    return SEG_OBJECT_BASE + OBJECT_VOCAB.index(name)


def deg(a: float) -> float:
    return math.radians(a)
