"""The navila-lh suite (version 4): 349 long-horizon instances in five splits over procedural layouts.

Splits (``suite["splits"]``): ``adapt`` (260, the adaptation pool: what adaptation sees), ``dev``
(15, for tuning scenes, stand-ins or agents), ``test`` (40, final tables only), ``adapt-ood``
(version 3's 24 adaptation instances, from families the test never uses: an out-of-family check)
and ``adapt-v2`` (version 2's 10 adaptation instances, kept for comparison). A layout *family* is a
room-graph shape (``layouts.SHAPES``); a layout is one family drawn with one seed (doorways,
colours, landmarks). The test split's instances come from families that no dev, adapt-ood or
adapt-v2 instance uses (``FAMILIES``), so tuning on dev has not seen a test room graph; the
adaptation pool is the paper's protocol, one distribution with disjoint instances: the test
families on layouts that no other split uses.

Every instance has at least one leg where context matters (each goal's ``hard`` lists them):
``out_of_view`` (the leg's target is outside the camera's field of view where the leg starts: the
VLA must turn to find it, and a buffer of the previous leg's frames misleads it), ``lookalike`` (a
same-coloured thing of another class within LOOKALIKE_M of the leg's straight path: a reasoner that
judges from the wrong frame confuses them; layouts place such distractors on purpose) and
``turn_door`` (a doorway reached right after a turn, whose approach frames the reasoner needs to
confirm the passage).

The suite is a versioned data file (``data/navila_lh_v4.json``) written by this module's generator;
loading never regenerates it, so results stay comparable across versions of the generator.
Version 4 keeps every record of version 3 (its 89 instances and 22 layouts, in order; its test,
dev and adapt-v2 splits; its adapt split as ``adapt-ood``) and adds the adaptation pool
(``adapt_pool``, ``POOL``): 13 new layouts of each of the five test families (seeds 1000 apart
from every earlier layout's, each geometry unlike every earlier one), 4 instances on each as the
test split has, made and accepted as the test split's are (``make_instance``, an instruction no
other instance has; no minimum of context-heavy legs), ids nav-089 to nav-348. The 24-instance
adaptation split could not see a 5-point gain (the paired SD between seeds is ~0.27 per instance:
80 % power needs ~230 instances) and came from families the test never uses. The pool is stored
in a seeded order (``envs_mjx.pools.balanced_order``) in which every prefix holds each family
within one instance of its share (every 5th prefix exactly) and each family's layouts take turns:
racing can score candidates on any prefix. ``generate_v3`` rebuilds version 3; version 3 changed
only version 2's adaptation split (on which the Initial Harness scored 96.7 %); version 1 (50
instances, 10/40 split, no dev split, the same layouts for adapt and test) and versions 2-3's data
files are in git history.

    python -m envs_mjx.go2.suite --write     # regenerate the data file (changes the suite!)
"""

from __future__ import annotations

import argparse
import json
import math
from functools import lru_cache
from pathlib import Path

import numpy as np

from envs_mjx.go2.constants import CAMERA_HFOV_DEG
from envs_mjx.go2.layouts import make_layout
from envs_mjx.go2.nav_task import (ROBOT_RADIUS, Geodesic, doorway_goal, landmark_goal, line_of_sight,
                                   segment_clearance)
from envs_mjx.pools import balanced_order

DATA = Path(__file__).parent / "data"
SUITE_FILE = DATA / "navila_lh_v4.json"
VERSION = "navila-lh/4"
SPLITS = {"adapt": 10, "dev": 15, "test": 40}  # version 2's instances per split, generated in this order
# families apart, each side with small and large room graphs (2/4/6 rooms; 3/3/4/5/4)
FAMILIES = {"adapt": ("two-rooms", "t-shape", "corridor"), "dev": ("two-rooms", "t-shape", "corridor"),
            "test": ("row-of-three", "l-shape", "square", "u-shape", "zigzag")}
LAYOUTS_PER_FAMILY = {"adapt": 1, "dev": 1, "test": 2}
# version 3's adaptation split (adapt_v3): the larger adapt room graphs, three new draws of each,
# instances with at least three context-heavy legs
ADAPT_V3 = {"n": 24, "families": ("t-shape", "corridor"), "layouts_per_family": 3, "min_hard": 3}
# version 4's adaptation pool: the test FAMILIES, each drawn on layouts_per_family new layouts (seeds
# seed_offset + 20 * family + k, apart from every earlier layout's), per_layout instances on each (as
# many as the test split has per layout), accepted as the test split's are; stored in a balanced order
POOL = {"families": FAMILIES["test"], "layouts_per_family": 13, "per_layout": 4, "seed_offset": 1000}
LOOKALIKE_M = 2.0  # a same-coloured distractor this near the leg's straight path makes it a lookalike leg
MAX_SIM_SECONDS, MAX_DECISIONS = 180.0, 128

_WALK = ("walk to the {t}", "head to the {t}", "go to the {t}", "pass by the {t}")
_STOP = ("stop by the {t}", "wait next to the {t}", "stop at the {t}")
_DOOR = ("go through the {t} into the {room}", "leave the {here} through the {t}",
         "walk through the {t}")


def _turn_word(heading, direction):
    d = math.atan2(direction[1], direction[0]) - heading
    d = (d + math.pi) % (2 * math.pi) - math.pi
    if abs(d) < math.radians(35):
        return ""
    if abs(d) > math.radians(135):
        return "turn around"
    return "turn left" if d > 0 else "turn right"


def _free_start(layout, rng, room):
    x0, y0, x1, y1 = layout["rooms"][room]["rect"]
    for _ in range(200):
        p = rng.uniform([x0 + 0.7, y0 + 0.7], [x1 - 0.7, y1 - 0.7])
        if segment_clearance(layout, p, p + 1e-3) > 0.5:
            return p
    return None


def _leg_ok(layout, a, goal, landmark_index=None):
    """The next goal is visible and reachable in a straight line from a (what a local skill needs)."""
    a = np.asarray(a, float)
    target, point = np.array(goal["target"]), np.array(goal["point"])
    n_walls = len(layout["walls"])
    ignore = None if landmark_index is None else n_walls + landmark_index
    if not line_of_sight(layout, a, target, ignore=ignore):
        return False
    if goal["kind"] == "doorway":
        return (segment_clearance(layout, a, target) > ROBOT_RADIUS
                and segment_clearance(layout, target, point) > ROBOT_RADIUS)
    lm = layout["landmarks"][landmark_index]
    facing = np.array([math.cos(lm["yaw"]), math.sin(lm["yaw"])])
    approach = (a - target) / max(np.linalg.norm(a - target), 1e-9)
    stand = np.array(goal["stand"])
    return (np.dot(approach, facing) > math.cos(math.radians(40))
            and np.linalg.norm(a - point) > goal["radius"] + 0.5
            and segment_clearance(layout, a, stand) > ROBOT_RADIUS)


def _point_segment(p, a, b) -> float:
    p, a, b = (np.asarray(v, float) for v in (p, a, b))
    t = np.clip(np.dot(p - a, b - a) / max(np.dot(b - a, b - a), 1e-9), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + t * (b - a))))


def _hard(layout, a, heading, goal, turn) -> list[str]:
    """Why a leg from a (robot heading ``heading``) to goal needs the right context."""
    tags = []
    d = np.asarray(goal["target"], float) - a
    off = (math.atan2(d[1], d[0]) - heading + math.pi) % (2 * math.pi) - math.pi
    if abs(off) > math.radians(CAMERA_HFOV_DEG / 2):
        tags.append("out_of_view")
    things = [(lm["cls"], lm["color"], lm["center"]) for lm in layout["landmarks"]]
    things += [("doorway", dr["color"], dr["center"]) for dr in layout["doorways"]]
    if any(color == goal["color"] and cls != goal["cls"]
           and _point_segment(c, a, goal["target"]) < LOOKALIKE_M for cls, color, c in things):
        tags.append("lookalike")
    if goal["kind"] == "doorway" and turn:
        tags.append("turn_door")
    return tags


def make_instance(layout: dict, rng: np.random.Generator, iid: str) -> dict | None:
    rooms = layout["rooms"]
    adj = {k: [] for k in range(len(rooms))}
    for door in layout["doorways"]:
        a, b = door["rooms"]
        adj[a].append((b, door))
        adj[b].append((a, door))
    room = int(rng.integers(len(rooms)))
    start = _free_start(layout, rng, room)
    if start is None:
        return None
    yaw = float(rng.uniform(-math.pi, math.pi))
    n_doors = int(rng.integers(1, 4))
    goals, clauses = [], []
    pos, heading, visited = start, yaw, {room}

    def add(goal, template, **fmt):
        nonlocal pos, heading
        lm_index = None
        if goal["kind"] == "landmark":
            lm_index = next(k for k, lm in enumerate(layout["landmarks"])
                            if (lm["cls"], lm["color"]) == (goal["cls"], goal["color"]))
        if not _leg_ok(layout, pos, goal, lm_index):
            return False
        direction = np.array(goal["target"]) - pos
        turn = _turn_word(heading, direction)
        text = template.format(t=f"{goal['color']} {goal['cls']}", **fmt)
        goal["clause"] = text
        goal["hard"] = _hard(layout, pos, heading, goal, turn)
        clauses.append(f"{turn} and {text}" if turn else text)
        goals.append(goal)
        end = np.array(goal.get("stand", goal["point"]))  # where the robot will be after it
        heading = math.atan2(*(end - pos)[::-1])
        pos = end
        return True

    lms_in = lambda r: [lm for lm in layout["landmarks"] if lm["room"] == r]  # noqa: E731
    if lms_in(room) and rng.random() < 0.6:
        lm = lms_in(room)[rng.integers(len(lms_in(room)))]
        if not add(landmark_goal(lm), _WALK[rng.integers(len(_WALK))]):
            return None
    for k in range(n_doors):
        options = [(r, d) for r, d in adj[room] if r not in visited]
        if not options:
            break
        nxt, door = options[rng.integers(len(options))]
        template = _DOOR[rng.integers(len(_DOOR))]
        if not add(doorway_goal(layout, door, room), template, room=rooms[nxt]["name"],
                   here=rooms[room]["name"]):
            return None
        room = nxt
        visited.add(room)
        last = k == n_doors - 1 or not [r for r, _ in adj[room] if r not in visited]
        cands = lms_in(room)
        if cands and not last and rng.random() < 0.6:
            lm = cands[rng.integers(len(cands))]
            if not add(landmark_goal(lm), _WALK[rng.integers(len(_WALK))]):
                return None
    finals = [lm for lm in lms_in(room)
              if all((g["cls"], g["color"]) != (lm["cls"], lm["color"]) for g in goals)]
    if not finals:
        return None
    if not add(landmark_goal(finals[rng.integers(len(finals))]), _STOP[rng.integers(len(_STOP))]):
        return None
    if len(goals) < 3 + (len(layout["rooms"]) > 3) or not any(g["hard"] for g in goals):
        return None
    text = ", ".join(clauses[:-1]) + ", then " + clauses[-1]
    shortest = Geodesic(layout, goals[-1].get("stand", goals[-1]["point"]))(start)
    if not math.isfinite(shortest):
        return None
    return {"id": iid, "layout": layout["name"], "start": [float(start[0]), float(start[1]), yaw],
            "instruction": text[0].upper() + text[1:] + ".", "goals": goals,
            "shortest_path": round(float(shortest), 3)}


def split_layouts(seed: int) -> dict[str, list[dict]]:
    """The layouts of each split: LAYOUTS_PER_FAMILY draws of each of its FAMILIES, seeds apart."""
    out = {}
    for si, split in enumerate(SPLITS):
        out[split] = [make_layout(f"{family}-{split[0]}{k}", family, seed + 100 * si + 10 * fi + k)
                      for fi, family in enumerate(FAMILIES[split]) for k in range(LAYOUTS_PER_FAMILY[split])]
    return out


def generate_v2(seed: int = 2026) -> dict:
    by_split = split_layouts(seed)
    instances, splits = [], {}
    for si, (split, n) in enumerate(SPLITS.items()):
        rng = np.random.default_rng([seed, si])
        layouts, ids, attempts = by_split[split], [], 0
        while len(ids) < n:
            layout = layouts[len(ids) % len(layouts)]  # each layout gets its share of the split
            attempts += 1
            if attempts > 100_000:
                raise RuntimeError(f"instance generation for the {split} split did not converge; check the layouts")
            inst = make_instance(layout, rng, f"nav-{len(instances):03d}")
            if inst is not None and all(inst["instruction"] != i["instruction"] for i in instances):
                instances.append(inst)
                ids.append(inst["id"])
        splits[split] = sorted(ids)
    return {"version": "navila-lh/2", "seed": seed, "max_sim_seconds": MAX_SIM_SECONDS,
            "max_decisions": MAX_DECISIONS, "layouts": [lay for ls in by_split.values() for lay in ls],
            "instances": instances, "splits": splits}


def adapt_v3(seed: int, first_id: int, n: int, families, layouts_per_family: int, min_hard: int):
    """Version 3's adaptation instances: n instances over further draws of the adapt FAMILIES (seeds
    apart from every version-2 layout), each with at least min_hard context-heavy legs."""
    layouts = [make_layout(f"{family}-a{k}", family, seed + 300 + 10 * FAMILIES["adapt"].index(family) + k)
               for family in families for k in range(1, layouts_per_family + 1)]
    rng = np.random.default_rng([seed, len(SPLITS)])
    instances, attempts = [], 0
    while len(instances) < n:
        layout = layouts[len(instances) % len(layouts)]
        attempts += 1
        if attempts > 100_000:
            raise RuntimeError("instance generation for the adapt split did not converge; check the layouts")
        inst = make_instance(layout, rng, f"nav-{first_id + len(instances):03d}")
        if (inst is not None and sum(bool(g["hard"]) for g in inst["goals"]) >= min_hard
                and all(inst["instruction"] != i["instruction"] for i in instances)):
            instances.append(inst)
    return layouts, instances


def generate_v3(seed: int = 2026) -> dict:
    """Version 3 as its data file held it (version 4 keeps every one of its records)."""
    v2 = generate_v2(seed)
    layouts, instances = adapt_v3(seed, len(v2["instances"]), **ADAPT_V3)
    splits = {**v2["splits"], "adapt": sorted(i["id"] for i in instances), "adapt-v2": v2["splits"]["adapt"]}
    return {**v2, "version": "navila-lh/3", "layouts": v2["layouts"] + layouts,
            "instances": v2["instances"] + instances, "splits": splits}


def _geometry(layout: dict) -> str:
    return json.dumps({k: v for k, v in layout.items() if k != "name"}, sort_keys=True)


def adapt_pool(seed: int, earlier: dict, families, layouts_per_family: int, per_layout: int, seed_offset: int):
    """Version 4's adaptation pool: (layouts, instances, order). New draws of the test families,
    each layout unlike every earlier one; instances as the test split's (make_instance, an
    instruction no other instance has), ids after the earlier ones; ``order`` the pool's ids in
    a seeded order whose every prefix is balanced across families and, within one, layouts."""
    layouts = [make_layout(f"{family}-p{k}", family, seed + seed_offset + 20 * fi + k)
               for fi, family in enumerate(families) for k in range(layouts_per_family)]
    seen = {_geometry(lay) for lay in earlier["layouts"]}
    for lay in layouts:
        if _geometry(lay) in seen:
            raise RuntimeError(f"pool layout {lay['name']} repeats an earlier layout; change seed_offset")
        seen.add(_geometry(lay))
    rng = np.random.default_rng([seed, len(SPLITS) + 1])
    first, texts = len(earlier["instances"]), {i["instruction"] for i in earlier["instances"]}
    instances, attempts = [], 0
    while len(instances) < per_layout * len(layouts):
        layout = layouts[len(instances) % len(layouts)]  # each layout gets its share
        attempts += 1
        if attempts > 200_000:
            raise RuntimeError("instance generation for the adapt pool did not converge; check the layouts")
        inst = make_instance(layout, rng, f"nav-{first + len(instances):03d}")
        if inst is not None and inst["instruction"] not in texts:
            instances.append(inst)
            texts.add(inst["instruction"])
    family = {lay["name"]: lay["family"] for lay in layouts}
    order = balanced_order([(i["id"], family[i["layout"]], i["layout"]) for i in instances], [seed, 4])
    return layouts, instances, order


def generate(seed: int = 2026) -> dict:
    v3 = generate_v3(seed)
    layouts, instances, order = adapt_pool(seed, v3, **POOL)
    splits = {"adapt": order, "adapt-ood": v3["splits"]["adapt"],
              **{k: v for k, v in v3["splits"].items() if k != "adapt"}}
    return {**v3, "version": VERSION, "layouts": v3["layouts"] + layouts,
            "instances": v3["instances"] + instances, "splits": splits}


@lru_cache(maxsize=None)
def load(path: str | None = None) -> dict:
    p = Path(path) if path else SUITE_FILE
    if not p.exists():
        raise FileNotFoundError(f"suite data file {p} is missing; regenerate it with "
                                f"`python -m envs_mjx.go2.suite --write`")
    data = json.loads(p.read_text())
    if data.get("version") != VERSION:
        raise ValueError(f"{p} holds suite version {data.get('version')!r}, expected {VERSION!r}")
    return data


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", action="store_true", help="regenerate the data file")
    ap.add_argument("--seed", type=int, default=2026)
    args = ap.parse_args(argv)
    data = generate(args.seed)
    if args.write:
        DATA.mkdir(exist_ok=True)
        SUITE_FILE.write_text(json.dumps(data, indent=1))
        print(f"wrote {SUITE_FILE}: {len(data['instances'])} instances, {len(data['layouts'])} layouts")
    else:
        for inst in data["instances"][:5]:
            print(inst["id"], inst["layout"], inst["instruction"])


if __name__ == "__main__":
    main()
