"""Navigation instances over layouts: ordered goals, geodesic distances and NaVILA-Bench metrics.

An instance (JSON-safe):
    {"id", "layout", "start": [x, y, yaw], "instruction",
     "goals": [{"kind": "doorway"|"landmark", "cls", "color", "target": [x, y], "point": [x, y],
                "radius", "clause"}], "shortest_path": metres}

``target`` is where the thing is (what a camera sees); ``point`` is where the robot should be when
the goal is done (past a doorway, in front of a landmark); success is measured at ``point``.
"""

from __future__ import annotations

import math

import numpy as np

from envs_mjx.go2.constants import LANDMARK_CLASSES, WALL_HALF_THICKNESS
from envs_mjx.go2.layouts import bounds, landmark_corners, landmark_facing

GRID = 0.1  # metres per cell of the occupancy grid
ROBOT_RADIUS = 0.28
GOAL_RADIUS = {"doorway": 1.0, "landmark": 0.5}  # landmark: slack beyond the stop distance


# ---- geometry -----------------------------------------------------------------------------------

def obstacles(layout: dict) -> list[np.ndarray]:
    """Obstacle footprints as [4, 2] rectangles: walls (with thickness) and landmarks."""
    out = []
    t = WALL_HALF_THICKNESS
    for x0, y0, x1, y1 in layout["walls"]:
        lo = (min(x0, x1) - t, min(y0, y1) - t)
        hi = (max(x0, x1) + t, max(y0, y1) + t)
        out.append(np.array([lo, (hi[0], lo[1]), hi, (lo[0], hi[1])]))
    out += [landmark_corners(lm) for lm in layout["landmarks"]]
    return out


def _seg_point_dist(a, b, p):
    """Distances from points p to segments a-b, broadcast over leading axes ([..., 2] each)."""
    ab = b - a
    t = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
    return np.linalg.norm(a + t[..., None] * ab - p, axis=-1)


def _orient(a, b, c):
    return np.sign((b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0]))


def _edges(layout: dict):
    """Every obstacle's four edges as start and end corners, [K, 4, 2] each."""
    boxes = np.stack(obstacles(layout))
    return boxes, np.roll(boxes, -1, axis=1)


def _crosses(a, b, e0, e1):
    """Which edges e0-e1 the segment a-b properly crosses, [K, 4]."""
    return (_orient(a, b, e0) != _orient(a, b, e1)) & (_orient(e0, e1, a) != _orient(e0, e1, b))


def segment_clearance(layout: dict, a, b) -> float:
    """Smallest distance between segment a-b and any obstacle (0 when it crosses one)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    e0, e1 = _edges(layout)
    if _crosses(a, b, e0, e1).any():
        return 0.0
    d = min(_seg_point_dist(e0, e1, a).min(), _seg_point_dist(e0, e1, b).min(), _seg_point_dist(a, b, e0).min())
    return float(d)


def line_of_sight(layout: dict, a, b, ignore: int | None = None) -> bool:
    """Whether b is visible from a at camera height (walls and landmarks block, except `ignore`)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    cross = _crosses(a, b, *_edges(layout)).any(axis=1)
    if ignore is not None and 0 <= ignore < len(cross):
        cross[ignore] = False
    return not cross.any()


class Geodesic:
    """Geodesic distance field to one point over the layout's free space (8-connected grid)."""

    def __init__(self, layout: dict, goal_xy):
        x0, y0, x1, y1 = bounds(layout)
        self.origin = np.array([x0 - 0.5, y0 - 0.5])
        nx, ny = int((x1 - x0 + 1) / GRID) + 1, int((y1 - y0 + 1) / GRID) + 1
        xs = self.origin[0] + GRID * np.arange(nx)
        ys = self.origin[1] + GRID * np.arange(ny)
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        free = np.ones((nx, ny), bool)
        for box in obstacles(layout):
            lo, hi = box.min(0) - ROBOT_RADIUS, box.max(0) + ROBOT_RADIUS
            if abs(box[1][0] - box[0][0]) > 1e-6 and abs(box[1][1] - box[0][1]) > 1e-6:
                # a rotated landmark: test against its inflated oriented box
                centre = box.mean(0)
                u = (box[1] - box[0]) / np.linalg.norm(box[1] - box[0])
                v = np.array([-u[1], u[0]])
                hu = np.linalg.norm(box[1] - box[0]) / 2 + ROBOT_RADIUS
                hv = np.linalg.norm(box[3] - box[0]) / 2 + ROBOT_RADIUS
                dx, dy = X - centre[0], Y - centre[1]
                free &= ~((np.abs(dx * u[0] + dy * u[1]) <= hu) & (np.abs(dx * v[0] + dy * v[1]) <= hv))
            else:
                free &= ~((X >= lo[0]) & (X <= hi[0]) & (Y >= lo[1]) & (Y <= hi[1]))
        self.free = free
        dist = np.full((nx, ny), np.inf)
        gi = self._index(goal_xy)
        dist[gi] = 0.0
        free = free.copy()
        free[gi] = True
        steps = [(1, 0, 1.0), (0, 1, 1.0), (1, 1, math.sqrt(2)), (1, -1, math.sqrt(2))]
        for _ in range(4 * (nx + ny)):  # relax until no cell improves
            before = dist.copy()
            for dx, dy, w in steps:
                for sx, sy in ((dx, dy), (-dx, -dy)):
                    src = np.roll(dist, (sx, sy), axis=(0, 1)) + w * GRID
                    dist = np.where(free, np.minimum(dist, src), np.inf)
            if np.array_equal(before, dist):
                break
        self.dist = dist

    def _index(self, xy):
        ij = np.round((np.asarray(xy, float) - self.origin) / GRID).astype(int)
        return int(np.clip(ij[0], 0, self.free.shape[0] - 1)), int(np.clip(ij[1], 0, self.free.shape[1] - 1))

    def __call__(self, xy) -> float:
        """Geodesic distance from xy (the nearest free cell's, if xy itself is inside an obstacle)."""
        i, j = self._index(xy)
        d = self.dist[i, j]
        if np.isfinite(d):
            return float(d)
        r = 1
        while r < 10:  # a robot pressed against a wall sits in the inflated band
            win = self.dist[max(i - r, 0):i + r + 1, max(j - r, 0):j + r + 1]
            if np.isfinite(win).any():
                return float(win[np.isfinite(win)].min() + r * GRID)
            r += 1
        return float(np.linalg.norm(np.asarray(xy) - (self.origin + GRID * np.array(np.unravel_index(
            np.nanargmin(np.where(np.isfinite(self.dist), self.dist, np.nan)), self.dist.shape)))))


# ---- goals ----------------------------------------------------------------------------------------

def doorway_goal(layout: dict, door: dict, from_room: int) -> dict:
    c = np.array(door["center"], float)
    to_room = door["rooms"][1] if door["rooms"][0] == from_room else door["rooms"][0]
    rc = np.array(layout["rooms"][to_room]["rect"], float).reshape(2, 2).mean(0)
    axis = np.array([0.0, 1.0]) if door["axis"] == "x" else np.array([1.0, 0.0])
    direction = axis * np.sign(np.dot(rc - c, axis))
    return {"kind": "doorway", "cls": "doorway", "color": door["color"], "target": c.tolist(),
            "point": (c + 1.0 * direction).tolist(), "radius": GOAL_RADIUS["doorway"],
            "room": to_room}


def landmark_goal(lm: dict) -> dict:
    """Being "by" a landmark: within reach of its footprint from any side. ``stand`` is where an
    approach from the front ends (the generator checks that path)."""
    (hx, hy, _), stop = LANDMARK_CLASSES[lm["cls"]]
    c = np.array(lm["center"], float)
    stand = c + landmark_facing(lm) * (hy + stop + 0.3)
    return {"kind": "landmark", "cls": lm["cls"], "color": lm["color"], "target": c.tolist(),
            "point": c.tolist(), "radius": round(max(hx, hy) + stop + GOAL_RADIUS["landmark"], 3),
            "stand": stand.tolist(), "room": lm["room"]}


# ---- metrics (as NaVILA-Bench computes them) ------------------------------------------------------

def episode_metrics(instance: dict, path_xy: np.ndarray, declared: bool) -> dict:
    """Success, SPL, navigation error, oracle success and path length of one rollout.

    path_xy: [T, 2] positions over the episode (every executor tick), start first.
    Success needs both the harness's stop declaration and the final position within the last
    goal's radius, as in NaVILA-Bench. ``shortest_path`` (geodesic, start to last goal) is stored
    in the instance by the suite generator.
    """
    goal = instance["goals"][-1]
    steps = np.linalg.norm(np.diff(path_xy, axis=0), axis=1) if len(path_xy) > 1 else np.zeros(0)
    path_length = float(steps.sum())
    # Distances to the goal are Euclidean (as NaVILA-Bench measures them); the geodesic field gives
    # the shortest-path length for SPL.
    errors = np.linalg.norm(np.asarray(path_xy) - np.array(goal["point"]), axis=1)
    nav_error = float(errors[-1])
    success = bool(declared and nav_error <= goal["radius"])
    shortest = float(instance["shortest_path"])
    spl = float(success) * shortest / max(path_length, shortest, 1e-9)
    return {"success": success, "spl": spl, "navigation_error": nav_error,
            "oracle_success": bool((errors <= goal["radius"]).any()), "path_length": path_length,
            "declared_complete": bool(declared)}


def goal_progress(instance: dict, path_xy: np.ndarray) -> int:
    """How many goals were reached in order (Euclidean, within radius) along the path."""
    k = 0
    for p in path_xy:
        if k < len(instance["goals"]):
            g = instance["goals"][k]
            if np.linalg.norm(p - np.array(g["point"])) <= g["radius"]:
                k += 1
    return k
