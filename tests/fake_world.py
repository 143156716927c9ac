"""A fake world for fast engine, sandbox and adapt tests: a point robot on a plane, two markers.

It runs the navigation harnesses (initial_nav.py, single_vla.py) unchanged, since it speaks the
same reasoner kinds and observation fields; physics is one jitted JAX step per tick, no MuJoCo.
Registered by one call, as a user's own world would be:

    register_world("tests.fake_world:WORLD")
"""

from __future__ import annotations

import math
import zlib

import jax
import jax.numpy as jnp
import numpy as np

from adahvla_jax.worlds import REVISIONS, World
from harness.api import Frame, Observation
from harness.reasoners.base import FrameView

MARKERS = ("red", "blue")
TICKS, SPEED, RADIUS, VIEW = 4, 0.25, 0.35, 4.0  # ticks per decision, m per tick, goal radius, view range


def load() -> dict:
    rng = np.random.default_rng(7)
    instances = []
    for k in range(16):
        order = list(MARKERS) if k % 2 == 0 else list(MARKERS[::-1])
        xy = {m: rng.uniform(-2.5, 2.5, 2).round(2).tolist() for m in MARKERS}
        instances.append({"id": f"fake_{k:02d}", "instruction": f"walk to the {order[0]} marker, then stop by "
                          f"the {order[1]} marker", "markers": xy, "order": order, "start": [0.0, 0.0, 0.0]})
    ids = [i["id"] for i in instances]
    return {"version": "fake-lh/1", "instances": instances, "splits": {"adapt": ids[:6], "test": ids[6:]},
            "max_decisions": 20}


class FakeVLA:
    """Walks to the marker its query names first (the whole instruction: the nearer one, ignoring
    order, and stops there for good, like the stand-in VLAs' long-instruction limit)."""

    name = "fake-vla"
    config = None

    def encode(self, text: str) -> dict:
        named = [m for m in MARKERS if m in text]
        first = min(named, key=text.index) if named else ""
        return {"target": np.int32(MARKERS.index(first) if first else -1),
                "nearest": np.bool_(len(named) > 1)}


def _step(pos, done, markers, target, nearest, active):
    """One decision's ticks for the batch: pos [B, 2], markers [B, 2, 2] -> pos, done, path [T, B, 2]."""
    d = jnp.linalg.norm(markers - pos[:, None], axis=-1)  # [B, 2]
    goal = jnp.where(nearest, jnp.argmin(d, -1), jnp.maximum(target, 0))
    aim = jnp.take_along_axis(markers, goal[:, None, None].repeat(2, -1), 1)[:, 0]
    moving = active & (target >= 0) & ~(done & nearest)

    def tick(p, _):
        v = aim - p
        n = jnp.linalg.norm(v, axis=-1, keepdims=True)
        p = jnp.where(moving[:, None], p + v / jnp.maximum(n, 1e-6) * jnp.minimum(n, SPEED), p)
        return p, p
    pos, path = jax.lax.scan(tick, pos, None, length=TICKS)
    arrived = jnp.linalg.norm(aim - pos, axis=-1) < 0.05
    return pos, done | (arrived & nearest), path, arrived


_STEP = jax.jit(_step)


class FakeProgram:
    dt = 1.0

    def __init__(self, suite: dict, env_config, instances: list[dict], executor):
        self.instances, self.max_seconds, self.max_decisions = instances, 60.0, suite["max_decisions"]
        self.markers = np.array([[i["markers"][m] for m in MARKERS] for i in instances], np.float32)
        B = len(instances)
        self.pos, self.done = np.zeros((B, 2), np.float32), np.zeros(B, bool)
        self.stopped, self.paths = np.zeros(B, bool), [[np.zeros(2)] for _ in range(B)]
        self.nan = np.array(["nan" in i["id"] for i in instances])

    def truth(self, b: int) -> dict:
        return {"instance": self.instances[b], "pose": self.pos[b].copy()}

    def init(self, keys):
        return None

    def views(self, R: int, t: float, live) -> dict:
        out = {}
        for b in live:
            d = np.linalg.norm(self.markers[b] - self.pos[b], axis=-1)
            seg = np.where(d < VIEW, np.arange(len(MARKERS)), -1).astype(np.int16)[None]
            rgb = np.full((4, 4, 3), 40 * R % 255, np.uint8)
            out[b] = FrameView(R, t, rgb, d[None].astype(np.float32), seg,
                               {"odometry": [float(self.pos[b, 0]), float(self.pos[b, 1]), 0.0], "speed": 0.0},
                               np.array([*self.pos[b], 0.0]))
        return out

    def observation(self, b: int, v: FrameView) -> Observation:
        return Observation(v.request_id, v.time, Frame(v.request_id, v.time, v.rgb, v.depth, v.segmentation),
                           {"stopped": bool(self.stopped[b]), "last_action": "", "actions": []}, v.proprioception)

    def pose_record(self, b: int):
        return [*self.pos[b], 0.0]

    def run(self, carry, query, ctx, active):
        pos, done, path, arrived = jax.device_get(_STEP(self.pos, self.done, self.markers, query["target"],
                                                        query["nearest"], active))
        finite = ~self.nan
        records = {}
        for b in np.flatnonzero(active & finite):
            self.pos[b], self.done[b], self.stopped[b] = pos[b], done[b], arrived[b]
            self.paths[b].extend(path[:, b])
            records[b] = (["move"] * TICKS, np.concatenate([path[:, b], np.zeros((TICKS, 1))], -1))
        return carry, finite, records

    def outcome(self, b: int, declared: bool, failed: bool):
        inst, path = self.instances[b], np.array(self.paths[b])
        goals = [np.array(inst["markers"][m]) for m in inst["order"]]
        reached, k = 0, 0
        for p in path:  # goals reached in order along the path
            if k < len(goals) and np.linalg.norm(p - goals[k]) < RADIUS:
                reached, k = reached + 1, k + 1
        final = bool(np.linalg.norm(path[-1] - goals[-1]) < RADIUS)
        metrics = {} if failed else {"success": bool(declared and final and reached == len(goals)),
                                     "goal_fraction": reached / len(goals)}
        return metrics, reached, path

    def close(self):
        pass


class FakeReasoner:
    """Privileged, like the oracle: reached within the radius; near a marker (within 4 radii) wrong
    with probability error_rate, by a hash of the question, so parent and child asked the same
    question agree (a premature "reached" is what confirming twice guards against)."""

    name, privileged = "fake-oracle", True

    def __init__(self, error_rate: float = 0.0, seed: int = 0):
        self.error_rate, self.seed = error_rate, seed

    def answer(self, kind, payload, frames, key, truth=None):
        if kind == "plan":
            text = payload["instruction"]
            named = sorted((m for m in MARKERS if m in text), key=text.index)
            return {"goals": [{"instruction": f"walk to the {m} marker", "completion": f"at the {m} marker",
                               "target": f"{m} marker"} for m in named]}
        inst, pose = truth["instance"], frames[-1].pose[:2]

        def dist(goal):
            m = goal.get("target", "").split()[0]
            return math.dist(pose, inst["markers"][m]) if m in MARKERS else math.inf

        def at(goal):
            return dist(goal) < RADIUS
        if kind == "goal_status":
            reached = at(payload["goal"])
            flip = zlib.crc32(f"{self.seed}/{key}/{frames[-1].request_id}".encode()) % 1000 < 1000 * self.error_rate
            if flip and dist(payload["goal"]) < 4 * RADIUS:
                reached = not reached
            return {"reached": reached, "visible": True, "direction": "ahead", "evidence": "fake"}
        return {"complete": bool(payload["remaining"]) and at(payload["remaining"][-1]), "evidence": "fake"}


class FakePerceiving(FakeReasoner):
    """Judges from the frames alone, like the perceiving reasoners: a marker is reached when the
    latest frame shows it within the radius; a marker seen between one and two radii away is taken
    for reached on one view in five (a hash of the view, so the same view, the same answer)."""

    name, privileged = "fake-perceiving", False

    def answer(self, kind, payload, frames, key, truth=None):
        if kind == "plan":
            return super().answer(kind, payload, frames, key, truth)
        f = frames[-1]

        def at(goal):
            m = goal.get("target", "").split()[0]
            if m not in MARKERS or f.segmentation[0, MARKERS.index(m)] < 0:
                return False
            d = float(f.depth[0, MARKERS.index(m)])
            return d < RADIUS or (d < 2 * RADIUS and zlib.crc32(f"{m}/{d:.2f}".encode()) % 5 == 0)
        if kind == "goal_status":
            return {"reached": at(payload["goal"]), "visible": True, "direction": "ahead", "evidence": "fake"}
        return {"complete": bool(payload["remaining"]) and at(payload["remaining"][-1]), "evidence": "fake"}


def reasoner(cfg, seed, api_key):
    return FakeReasoner(cfg.reasoner_error, seed)


def perceiving(cfg, seed, api_key):
    return FakePerceiving(seed=seed)


WORLD = World(
    name="fake", suites={"fake-lh": "tests.fake_world:load"}, program="tests.fake_world:FakeProgram",
    default_executor="fake-vla", split_exact=True, executors={"fake-vla": "tests.fake_world:FakeVLA"},
    harnesses={"initial": REVISIONS / "initial_nav.py", "single-vla": REVISIONS / "single_vla.py"},
    reasoners={"oracle": "tests.fake_world:reasoner", "perceiving": "tests.fake_world:perceiving",
               "openai": "adahvla_jax.worlds.navigation.spec:openai"},
    default_reasoner="oracle",  # the engine, evaluate and adapt tests count on its seed-dependent errors
    camera=(4, 1),
    metrics=(("SR (%)", "success_rate", True), ("goals (%)", "goal_fraction", True)))
