"""The arena-lh-l1 / arena-lh-l2 suites: 325 long-horizon table-top instances each, in four splits.

Splits (``suite["splits"]``): ``adapt`` (260, the adaptation pool: what adaptation sees), ``dev``
(15, for tuning scenes, stand-ins or agents), ``test`` (40, final tables only) and the earlier
versions' 10 adaptation instances (``adapt-v2`` in L1, ``adapt-v3`` in L2; ``old_adapt_split``),
kept for comparison. The base draw (``generate``: 50 instances from one seed, 10 adapt / 40 test by
a seeded permutation, 15 dev from a seed DEV_SEED_OFFSET apart) holds, record for record, what L1
version 2 and L2 version 3 held. L1 version 3 and L2 version 4 add the adaptation pool
(``adapt_pool``): N_POOL draws of the same generator from a seed POOL_SEED_OFFSET apart, accepted as
the test split's are, each on a *scene* (the set of six objects on the table) and with an
instruction that no base instance has, ids after the base ones. A *family* (``pool_family``) is L1's
number of skills (2 or 3) or L2's workflow kind (drawer_in, drawer_out, swap, clear_stack,
chain_drawer); the pool has the test split's families in the generator's proportions and is stored
in a seeded order in which every prefix holds each family within one instance of its share
(``envs_mjx.pools.balanced_order``), so racing can score candidates on any prefix. Ten adaptation
instances could not see a 5-point gain (80 % power needs ~230).

In the style of VLA-Arena's Long Horizon levels: L1 chains 2-3 independent pick-and-place skills
(any order works); L2 are longer workflows, 3-4 stages with 2-3 objects moved, whose stages depend
on each other (open the drawer before putting the egg in and close it after; take the mango out of
the box before putting the peach in). These workflows came with L2 version 2: version 1 had 2-3 stages with one or two
objects moved, as many skills as L1, and was no harder for a harness that got its stages right.
Each instance is a versioned data file entry written by this deterministic generator; loading
never regenerates, so results stay comparable across generator versions.

    python -m envs_mjx.panda.suite --write     # regenerate the data files (changes the suites!)
"""

from __future__ import annotations

import argparse
import json
import math
from functools import lru_cache
from pathlib import Path

import numpy as np

from envs_mjx.panda import constants as C
from envs_mjx.pools import balanced_order

DATA = Path(__file__).parent / "data"
SUITES = ("arena-lh-l1", "arena-lh-l2")
N_INSTANCES, N_ADAPT, N_DEV = 50, 10, 15  # N_INSTANCES: adapt + test
SEEDS = {"arena-lh-l1": 2027, "arena-lh-l2": 3027}
DEV_SEED_OFFSET = 500
# the adaptation pool: N_POOL further draws (seed POOL_SEED_OFFSET apart) on scenes (object sets) that
# no earlier instance has, in a balanced order (see pool_family)
N_POOL, POOL_SEED_OFFSET = 260, 700
VERSIONS = {"arena-lh-l1": 3, "arena-lh-l2": 4}


def version(name: str) -> str:
    return f"{name}/{VERSIONS[name]}"


def suite_file(name: str) -> Path:
    if name not in SUITES:
        raise ValueError(f"unknown suite {name!r}; known: {', '.join(SUITES)}")
    return DATA / f"{name.replace('-', '_')}_v{VERSIONS[name]}.json"


def _lying_quat(yaw: float) -> list[float]:
    """A capsule on its side (local z horizontal), turned by yaw about the vertical."""
    qy = np.array([math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0])
    qz = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
    w1, x1, y1, z1 = qz
    w2, x2, y2, z2 = qy
    q = [w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
         w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2]
    return [round(v, 6) for v in q]


def _footprint(name: str, kind: str) -> tuple[float, float]:
    """(radius on the table, resting centre height) of a catalogue object."""
    if kind == "box":
        return C.BLOCK_HALF * 1.42, C.BLOCK_HALF
    _, size, _ = C.FRUIT[name]
    return (size[0] if kind == "sphere" else size[0] + size[1]), size[0]


def _container_radius(name: str) -> float:
    inner, _, _, wall_t, _ = C.CONTAINERS[name]
    return (inner + wall_t) * 1.42


CLEARANCE = 0.02  # metres between two footprints on the table


def _sample_xy(rng, r, taken, tries: int = 500):
    """The first of up to ``tries`` uniform draws in the work area that is in reach and clear of
    ``taken``, or None. Candidates are drawn in blocks and checked at once; the generator is then
    left exactly where one draw at a time would have left it (after the accepted draw), so the
    stream, and every instance after this one, is unchanged."""
    low = np.array([C.WORK_X[0] + r, C.WORK_Y[0] + r])
    high = np.array([C.WORK_X[1] - r, C.WORK_Y[1] - r])
    done = 0
    while done < tries:
        n = min(tries - done, 16 if done == 0 else tries)
        state = rng.bit_generator.state
        xy = low + (high - low) * rng.random((n, 2))  # what rng.uniform(low, high) computes, n times
        reach = np.hypot(xy[:, 0], xy[:, 1])
        ok = (C.REACH[0] <= reach) & (reach <= C.REACH[1])
        for x, y, rr in taken:
            ok &= np.hypot(xy[:, 0] - x, xy[:, 1] - y) >= r + rr + CLEARANCE
        hit = np.flatnonzero(ok)
        if len(hit):
            k = int(hit[0])
            rng.bit_generator.state = state
            rng.random(2 * (k + 1))
            return [round(float(xy[k, 0]), 4), round(float(xy[k, 1]), 4)]
        done += n
    return None


def _pick_objects(rng):
    spheres = [n for n, v in C.FRUIT.items() if v[0] == "sphere"]
    capsules = [n for n, v in C.FRUIT.items() if v[0] == "capsule"]
    blocks = [f"{c} block" for c in C.BLOCK_COLORS]
    names = []
    for pool in (spheres, capsules, blocks):
        names += [str(n) for n in rng.choice(pool, 2, replace=False)]
    return names  # in OBJECT_SLOTS order


def _place_name(place):
    return {"plate": "the plate", "bowl": "the bowl", "box": "the box", "drawer": "the drawer"}.get(place, f"the {place}")


def _placement(rng, obj, place):
    """A (text, predicate) pair for putting obj on/in place."""
    if place in ("bowl", "box", "drawer"):
        verb = ["put the {o} in {p}", "place the {o} into {p}", "pick up the {o} and put it in {p}"]
        pred = ["In", obj, place]
    else:
        verb = ["put the {o} on {p}", "place the {o} on {p}", "pick up the {o} and place it on {p}"]
        pred = ["On", obj, place]
    return verb[rng.integers(len(verb))].format(o=obj, p=_place_name(place)), pred


def _layout(rng, names, inside=None):
    """Container positions and object poses; inside maps an object to the container it starts in."""
    inside = inside or {}
    taken, containers = [(0.0, 0.0, 0.25)], {}  # keep the robot's base clear
    for c in C.CONTAINER_NAMES:
        xy = _sample_xy(rng, _container_radius(c), taken)
        if xy is None:
            return None
        containers[c] = xy
        taken.append((*xy, _container_radius(c)))
    objects = []
    for (slot, kind), name in zip(C.OBJECT_SLOTS, names):
        r, z = _footprint(name, kind)
        where = inside.get(name)
        if where == "drawer":
            xy = [C.CABINET_POS[0], C.CABINET_POS[1]]
            z += C.DRAWER_FLOOR_Z
        elif where is not None:
            xy = list(containers[where])
            z += C.CONTAINERS[where][1]
        else:
            xy = _sample_xy(rng, r, taken)
            if xy is None:
                return None
            taken.append((*xy, r))
        yaw = float(rng.uniform(-math.pi, math.pi))
        if kind == "capsule":
            quat = _lying_quat(yaw)
        elif kind == "box":
            quat = [round(math.cos(yaw / 2), 6), 0.0, 0.0, round(math.sin(yaw / 2), 6)]
        else:
            quat = [1.0, 0.0, 0.0, 0.0]
        objects.append({"slot": slot, "name": name, "pos": [xy[0], xy[1], round(z + 0.001, 4)], "quat": quat})
    return containers, objects


def _l1(rng, names):
    """2-3 independent placements; targets are containers or a block."""
    n = int(rng.integers(2, 4))
    blocks = [o for o in names if o.endswith("block")]
    subjects = [str(s) for s in rng.permutation(names)]
    stages, used_targets = [], []
    for obj in subjects:
        if len(stages) == n:
            break
        if obj in used_targets:
            continue
        targets = ["plate", "bowl", "box"] + [b for b in blocks if b != obj and b not in [s["subject"] for s in stages]]
        place = targets[rng.integers(len(targets))]
        if place in used_targets and place.endswith("block"):
            continue
        text, pred = _placement(rng, obj, place)
        stages.append({"text": text, "goal": [pred], "requires": [], "subject": obj})
        used_targets.append(place)
    return stages, {}, 0.0


def _l2(rng, names):
    """A 3-4 stage workflow with dependencies; x, y are fruit, b a block, place a table container."""
    kind = ["drawer_in", "drawer_out", "swap", "clear_stack", "chain_drawer"][rng.integers(5)]
    fruit = [o for o in names if not o.endswith("block")]
    blocks = [o for o in names if o.endswith("block")]
    x, y = [str(v) for v in rng.choice(fruit, 2, replace=False)]
    b = str(blocks[rng.integers(2)])
    place = ["plate", "bowl", "box"][rng.integers(3)]
    if kind in ("swap", "clear_stack"):  # x starts in a container: it must fit lying down
        fits = [o for o in fruit if _footprint(o, C.FRUIT[o][0])[0] <= 0.06]
        x = str(fits[rng.integers(len(fits))])
        y = str([o for o in fruit if o != x][rng.integers(len(fruit) - 1)])
    open_, close = {"text": "open the drawer", "goal": [["Open"]]}, {"text": "close the drawer", "goal": [["Closed"]]}
    if kind == "drawer_in":  # the drawer closed over x, then an independent placement
        put, other = _placement(rng, x, "drawer"), _placement(rng, b, place)
        stages = [dict(open_, requires=[]), {"text": put[0], "goal": [put[1]], "requires": [0]},
                  dict(close, goal=[["Closed"], put[1]], requires=[1]),
                  {"text": other[0], "goal": [other[1]], "requires": []}]
        return stages, {}, 0.0
    if kind == "drawer_out":  # x out of the drawer before y goes in
        put, into = _placement(rng, x, place), _placement(rng, y, "drawer")
        stages = [dict(open_, requires=[]),
                  {"text": f"take the {x} out of the drawer and put it {'in' if place != 'plate' else 'on'} the {place}",
                   "goal": [put[1], ["Not", ["In", x, "drawer"]]], "requires": [0]},
                  {"text": into[0], "goal": [into[1]], "requires": [1]},
                  dict(close, goal=[["Closed"], into[1]], requires=[2])]
        return stages, {x: "drawer"}, 0.0
    if kind == "swap":  # x out of its container before y goes in; then b where x was put
        box = ["bowl", "box"][rng.integers(2)]
        out, put = _placement(rng, x, "plate"), _placement(rng, y, box)
        last = _placement(rng, b, "box" if box == "bowl" else "bowl")
        stages = [{"text": f"take the {x} out of the {box} and put it on the plate",
                   "goal": [out[1], ["Not", ["In", x, box]]], "requires": []},
                  {"text": put[0], "goal": [put[1], out[1]], "requires": [0]},
                  {"text": last[0], "goal": [last[1]], "requires": []}]
        return stages, {x: box}, 0.0
    if kind == "clear_stack":
        stages = [{"text": f"take the {x} off the plate", "goal": [["Not", ["On", x, "plate"]]], "requires": []},
                  {"text": f"put the {b} on the plate", "goal": [["On", b, "plate"]], "requires": [0]},
                  {"text": f"put the {x} on the {b}", "goal": [["On", x, b], ["On", b, "plate"]], "requires": [1]}]
        return stages, {x: "plate"}, 0.0
    # chain_drawer: the drawer starts open; an independent placement, then x in and the drawer closed.
    first, put = _placement(rng, y, place), _placement(rng, x, "drawer")
    stages = [{"text": first[0], "goal": [first[1]], "requires": []},
              {"text": put[0], "goal": [put[1]], "requires": []},
              dict(close, goal=[["Closed"], put[1]], requires=[1])]
    return stages, {}, C.DRAWER_RANGE[1]


def _final_goal(stages):
    """The conjunction every stage leaves true at the end (Open is transient: the drawer is
    closed again later)."""
    goal = []
    for s in stages:
        for p in s["goal"]:
            if p[0] != "Open" and p not in goal:
                goal.append(p)
    if ["Closed"] in goal:
        goal = [p for p in goal if p != ["Closed"]] + [["Closed"]]
    return goal


def _instruction(stages):
    texts = [s["text"] for s in stages]
    text = ", ".join(texts[:-1]) + ", then " + texts[-1] if len(texts) > 1 else texts[0]
    return text[0].upper() + text[1:] + "."


def make_instance(level: str, rng, iid: str) -> dict | None:
    names = _pick_objects(rng)
    stages, inside, drawer = (_l1 if level == "arena-lh-l1" else _l2)(rng, names)
    if len(stages) < 2:
        return None
    lay = _layout(rng, names, inside)
    if lay is None:
        return None
    containers, objects = lay
    for s in stages:
        s.pop("subject", None)
    return {"id": iid, "level": level, "instruction": _instruction(stages), "containers": containers,
            "drawer": drawer, "objects": objects, "stages": stages, "goal": _final_goal(stages)}


def generate(name: str, seed: int | None = None) -> dict:
    """The base draw: adapt (10) and test (40) from one seed, dev (15) from another; what earlier
    versions held and what the demonstration draws use. The data file is ``generate_suite``'s."""
    seed = SEEDS[name] if seed is None else seed
    rng = np.random.default_rng(seed)
    prefix = "l1" if name.endswith("l1") else "l2"
    instances, attempts = [], 0
    while len(instances) < N_INSTANCES:
        attempts += 1
        if attempts > 10_000:
            raise RuntimeError("instance generation did not converge")
        inst = make_instance(name, rng, f"{prefix}-{len(instances):03d}")
        if inst is not None:
            instances.append(inst)
    order = list(np.random.default_rng(seed + 1).permutation(N_INSTANCES))
    adapt = sorted(instances[k]["id"] for k in order[:N_ADAPT])
    test = sorted(instances[k]["id"] for k in order[N_ADAPT:])
    dev_rng, dev = np.random.default_rng(seed + DEV_SEED_OFFSET), []
    while len(dev) < N_DEV:
        attempts += 1
        if attempts > 20_000:
            raise RuntimeError("dev instance generation did not converge")
        inst = make_instance(name, dev_rng, f"{prefix}-{len(instances):03d}")
        if inst is not None and all(inst["instruction"] != i["instruction"] for i in instances):
            instances.append(inst)
            dev.append(inst["id"])
    return {"version": version(name), "seed": seed, "max_steps": C.MAX_STEPS, "control_dt": C.CONTROL_DT,
            "instances": instances, "splits": {"adapt": adapt, "dev": dev, "test": test}}


def scene(inst: dict) -> frozenset:
    """An instance's scene: the set of objects on the table."""
    return frozenset(o["name"] for o in inst["objects"])


def pool_family(inst: dict) -> str:
    """The task family a record was drawn from: L1 by its number of skills, L2 by its workflow
    (read from the stage structure ``_l2`` writes; each kind has its own)."""
    st = inst["stages"]
    if inst["level"] == "arena-lh-l1":
        return f"{len(st)}-skill"
    if inst["drawer"] > 0:
        return "chain_drawer"
    if st[0]["text"] == "open the drawer":
        return "drawer_out" if st[1]["text"].startswith("take the") else "drawer_in"
    return "clear_stack" if "off the plate" in st[0]["text"] else "swap"


def adapt_pool(name: str, seed: int, earlier: list[dict]) -> tuple[list[dict], list[str]]:
    """(instances, order): N_POOL draws of the test split's generator from their own seed, accepted
    as the test split's are (any instance make_instance gives) when neither its scene nor its
    instruction is an earlier instance's; ``order`` their ids, every prefix balanced across pool
    families. Pool instances may share a wording among themselves (test instances do): L2's short
    workflows have few, and a pool-wide unique-instruction rule would shrink their share below
    the test split's."""
    prefix = "l1" if name.endswith("l1") else "l2"
    rng, instances, attempts = np.random.default_rng(seed + POOL_SEED_OFFSET), [], 0
    scenes, texts = {scene(i) for i in earlier}, {i["instruction"] for i in earlier}
    while len(instances) < N_POOL:
        attempts += 1
        if attempts > 50_000:
            raise RuntimeError("adapt pool generation did not converge")
        inst = make_instance(name, rng, f"{prefix}-{len(earlier) + len(instances):03d}")
        if inst is not None and scene(inst) not in scenes and inst["instruction"] not in texts:
            instances.append(inst)
    order = balanced_order([(i["id"], pool_family(i), "") for i in instances], seed + POOL_SEED_OFFSET + 1)
    return instances, order


def generate_suite(name: str, seed: int | None = None) -> dict:
    """The current version's data: the base draw, its adapt split kept as ``adapt-v{N-1}``, and the
    adaptation pool as ``adapt``."""
    base = generate(name, seed)
    instances, order = adapt_pool(name, base["seed"], base["instances"])
    sp = base["splits"]
    return {**base, "instances": base["instances"] + instances,
            "splits": {"adapt": order, "dev": sp["dev"], "test": sp["test"], old_adapt_split(name): sp["adapt"]}}


def old_adapt_split(name: str) -> str:
    return f"adapt-v{VERSIONS[name] - 1}"


@lru_cache(maxsize=None)
def load(name: str, path: str | None = None) -> dict:
    p = Path(path) if path else suite_file(name)
    if not p.exists():
        raise FileNotFoundError(f"suite data file {p} is missing; regenerate it with "
                                f"`python -m envs_mjx.panda.suite --write`")
    data = json.loads(p.read_text())
    if data.get("version") != version(name):
        raise ValueError(f"{p} holds suite version {data.get('version')!r}, expected {version(name)!r}")
    return data


def load_l1() -> dict:
    return load("arena-lh-l1")


def load_l2() -> dict:
    return load("arena-lh-l2")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", action="store_true", help="regenerate the data files")
    args = ap.parse_args(argv)
    for name in SUITES:
        data = generate_suite(name)
        if args.write:
            DATA.mkdir(exist_ok=True)
            suite_file(name).write_text(json.dumps(data, indent=1))
            print(f"wrote {suite_file(name)}: {len(data['instances'])} instances")
        else:
            for inst in data["instances"][:3]:
                print(inst["id"], inst["instruction"])


if __name__ == "__main__":
    main()
