"""Procedural indoor layouts: rooms on a grid of CELL-sized cells, walls with doorways, and named,
coloured landmarks. Plain data (JSON-safe dicts), so a suite stores its layouts in its data file.

A layout:
    {"name", "cells": [[i, j], ...], "rooms": [{"name", "cell", "rect": [x0, y0, x1, y1]}],
     "walls": [[x0, y0, x1, y1], ...]              centre lines, axis-aligned
     "doorways": [{"color", "center": [x, y], "axis": "x"|"y", "rooms": [a, b]}],
     "landmarks": [{"cls", "color", "center": [x, y], "yaw", "room"}]}
"""

from __future__ import annotations

import math

import numpy as np

from envs_mjx.go2.constants import (CELL, COLOR_NAMES, DOOR_WIDTH, LANDMARK_CLASSES, N_DOORWAYS,
                                    N_LANDMARKS, N_WALLS, ROOM_NAMES, WALL_HALF_THICKNESS)

# Cell sets of the layout shapes: a row, an L, a square, a T, a U, a corridor with side rooms.
SHAPES = {
    "two-rooms": [(0, 0), (1, 0)],
    "row-of-three": [(0, 0), (1, 0), (2, 0)],
    "l-shape": [(0, 0), (1, 0), (1, 1)],
    "square": [(0, 0), (1, 0), (0, 1), (1, 1)],
    "t-shape": [(0, 0), (1, 0), (2, 0), (1, 1)],
    "u-shape": [(0, 0), (0, 1), (1, 0), (2, 0), (2, 1)],
    "corridor": [(0, 0), (1, 0), (2, 0), (0, 1), (2, 1), (1, 1)],
    "zigzag": [(0, 0), (1, 0), (1, 1), (2, 1)],
}


def _edges(cells):
    cellset = set(cells)
    inner, outer = [], []
    for (i, j) in cells:
        for di, dj in ((1, 0), (0, 1), (-1, 0), (0, -1)):
            n = (i + di, j + dj)
            if n in cellset:
                if (i, j) < n:
                    inner.append(((i, j), n))
            else:
                outer.append(((i, j), (di, dj)))
    return inner, outer


def _edge_segment(cell, d):
    """Centre line of the wall on side d=(di, dj) of a cell."""
    i, j = cell
    x0, y0 = i * CELL, j * CELL
    if d == (1, 0):
        return [x0 + CELL, y0, x0 + CELL, y0 + CELL]
    if d == (-1, 0):
        return [x0, y0, x0, y0 + CELL]
    if d == (0, 1):
        return [x0, y0 + CELL, x0 + CELL, y0 + CELL]
    return [x0, y0, x0 + CELL, y0]


LOOKALIKE_P = 0.5  # chance that a room's further landmark shares a colour with something in the room


def make_layout(name: str, shape: str, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    cells = SHAPES[shape]
    index = {c: k for k, c in enumerate(cells)}
    inner, outer = _edges(cells)
    # Doorways: a random spanning tree over adjacent rooms, plus one extra loop edge when possible.
    order = list(rng.permutation(len(inner)))
    parent = list(range(len(cells)))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    door_edges, spare = [], []
    for k in order:
        a, b = index[inner[k][0]], index[inner[k][1]]
        if find(a) != find(b):
            parent[find(a)] = find(b)
            door_edges.append(inner[k])
        else:
            spare.append(inner[k])
    if spare and rng.random() < 0.5:
        door_edges.append(spare[0])
    colors = list(rng.permutation(COLOR_NAMES))
    walls, doorways = [], []
    for (a, b) in inner:
        d = (b[0] - a[0], b[1] - a[1])
        seg = _edge_segment(a, d)
        if (a, b) not in door_edges:
            walls.append(seg)
            continue
        offset = float(rng.uniform(-0.9, 0.9))
        if d == (1, 0):  # wall along y
            cy = (seg[1] + seg[3]) / 2 + offset
            walls += [[seg[0], seg[1], seg[0], cy - DOOR_WIDTH / 2], [seg[0], cy + DOOR_WIDTH / 2, seg[0], seg[3]]]
            center, axis = [seg[0], cy], "y"
        else:  # wall along x
            cx = (seg[0] + seg[2]) / 2 + offset
            walls += [[seg[0], seg[1], cx - DOOR_WIDTH / 2, seg[1]], [cx + DOOR_WIDTH / 2, seg[1], seg[2], seg[1]]]
            center, axis = [cx, seg[1]], "x"
        doorways.append({"color": colors[len(doorways)], "center": center, "axis": axis,
                         "rooms": [index[a], index[b]]})
    walls += [_edge_segment(c, d) for c, d in outer]
    room_names = list(rng.permutation(ROOM_NAMES[:-1]))
    rooms = [{"name": room_names[k], "cell": list(c),
              "rect": [c[0] * CELL, c[1] * CELL, (c[0] + 1) * CELL, (c[1] + 1) * CELL]}
             for k, c in enumerate(cells)]
    landmarks = _place_landmarks(rng, rooms, doorways, per_room=2 if len(cells) <= 6 else 1)
    layout = {"name": name, "shape": shape, "family": shape, "seed": seed, "cells": [list(c) for c in cells],
              "rooms": rooms, "walls": walls, "doorways": doorways, "landmarks": landmarks}
    check_layout(layout)
    return layout


def _place_landmarks(rng, rooms, doorways, per_room):
    """Landmarks against the walls; with LOOKALIKE_P a room's further landmark takes the colour of
    one already in the room or of one of its doorways (another class): a look-alike distractor."""
    used, out = set(), []
    classes = list(LANDMARK_CLASSES)
    for r, room in enumerate(rooms):
        x0, y0, x1, y1 = room["rect"]
        placed = []
        door_colors = [d["color"] for d in doorways if r in d["rooms"]]
        for _ in range(per_room):
            lookalike = bool(placed) and rng.random() < LOOKALIKE_P
            for _attempt in range(50):
                cls = classes[rng.integers(len(classes))]
                color = COLOR_NAMES[rng.integers(len(COLOR_NAMES))]
                if lookalike:
                    same = [p["color"] for p in placed] + door_colors
                    color = same[rng.integers(len(same))]
                if (cls, color) in used:
                    continue
                (hx, hy, _hz) = LANDMARK_CLASSES[cls][0]
                side = int(rng.integers(4))  # which wall it stands against
                yaw = (math.pi / 2, -math.pi / 2, 0.0, math.pi)[side]  # facing into the room
                gap = WALL_HALF_THICKNESS + 0.05 + hy
                t = float(rng.uniform(0.25, 0.75))
                if side == 0:  # south wall, faces +y
                    c = [x0 + t * CELL, y0 + gap]
                elif side == 1:  # north wall, faces -y
                    c = [x0 + t * CELL, y1 - gap]
                elif side == 2:  # west wall, faces +x
                    c = [x0 + gap, y0 + t * CELL]
                else:  # east wall, faces -x
                    c = [x1 - gap, y0 + t * CELL]
                cand = {"cls": cls, "color": color, "center": c, "yaw": yaw, "room": r}
                if _landmark_clear(cand, placed, doorways, room["rect"]):
                    used.add((cls, color))
                    placed.append(cand)
                    break
        out += placed
    return out


def landmark_corners(lm: dict) -> np.ndarray:
    """Footprint corners [4, 2] of a landmark box (its local x lies along the wall it faces from)."""
    (hx, hy, _hz) = LANDMARK_CLASSES[lm["cls"]][0]
    # Facing direction is the box's local +y rotated by (yaw - pi/2).
    a = lm["yaw"] - math.pi / 2
    ca, sa = math.cos(a), math.sin(a)
    local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    return local @ np.array([[ca, sa], [-sa, ca]]) + np.array(lm["center"])


def landmark_facing(lm: dict) -> np.ndarray:
    return np.array([math.cos(lm["yaw"]), math.sin(lm["yaw"])])


def _landmark_clear(cand, placed, doorways, rect):
    box = landmark_corners(cand)
    lo, hi = box.min(0), box.max(0)
    if lo[0] < rect[0] or lo[1] < rect[1] or hi[0] > rect[2] or hi[1] > rect[3]:
        return False
    for d in doorways:  # keep 1.3 m of every doorway free
        if np.all(np.abs(np.clip(d["center"], lo, hi) - np.array(d["center"])) < 1.3):
            return False
    for p in placed:
        q = landmark_corners(p)
        if not (hi[0] + 0.6 < q.min(0)[0] or q.max(0)[0] + 0.6 < lo[0]
                or hi[1] + 0.6 < q.min(0)[1] or q.max(0)[1] + 0.6 < lo[1]):
            return False
    return True


def check_layout(layout: dict) -> None:
    """Raise ValueError if a layout does not fit the compiled slot structure."""
    for key, cap in (("walls", N_WALLS), ("landmarks", N_LANDMARKS), ("doorways", N_DOORWAYS)):
        if len(layout[key]) > cap:
            raise ValueError(f"layout {layout['name']!r} has {len(layout[key])} {key}; the scene has "
                             f"{cap} slots (envs_mjx/go2/constants.py)")
    pairs = [(lm["cls"], lm["color"]) for lm in layout["landmarks"]]
    if len(set(pairs)) != len(pairs):
        raise ValueError(f"layout {layout['name']!r} repeats a (class, colour) landmark")


def room_of(layout: dict, xy) -> int:
    for k, room in enumerate(layout["rooms"]):
        x0, y0, x1, y1 = room["rect"]
        if x0 <= xy[0] <= x1 and y0 <= xy[1] <= y1:
            return k
    return -1


def bounds(layout: dict) -> tuple[float, float, float, float]:
    w = np.array(layout["walls"])
    return float(w[:, [0, 2]].min()), float(w[:, [1, 3]].min()), float(w[:, [0, 2]].max()), float(w[:, [1, 3]].max())
