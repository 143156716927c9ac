"""The rollout engine: a Python loop over decision boundaries, one jitted segment between them.

A batch holds (candidate, instance, repeat) triples, so several harness revisions are scored in one
batch. At each boundary every unfinished instance's harness revision (in its sandboxed worker) reads
its observation and returns a Handoff; the engine encodes the queries into fixed arrays and runs
one segment for the whole batch. A harness failure, a malformed handoff or non-finite physics ends
only that instance, with the reason recorded.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import jax
import numpy as np

from adahvla_jax.evidence import EvidenceLog
from adahvla_jax.segment import make_segment
from envs_mjx.go2 import constants as C
from envs_mjx.go2.nav_env import EnvConfig, NavBatch
from envs_mjx.go2.nav_task import episode_metrics, goal_progress
from executors.base import ACTIONS, Context
from executors.locomotion import for_body
from harness.api import Frame, Observation, Task
from harness.reasoners.grounded import FrameView
from harness.reasoners.schema import validate_reply
from harness.sandbox import HarnessPool


@dataclass(frozen=True)
class RolloutConfig:
    repeats: int = 3
    seed: int = 0
    max_decisions: int = 128
    max_seconds: float = 180.0
    decision_timeout_s: float = 10.0
    harness_memory_mb: int = 2048


@dataclass
class Item:
    """One rollout: a harness revision (by digest) on one instance, one repeat."""

    key: str
    digest: str
    instance: dict
    repeat: int
    options: dict = field(default_factory=dict)


@dataclass
class Outcome:
    key: str
    digest: str
    instance_id: str
    repeat: int
    status: str = "running"  # completed | timeout | failed
    reason: str = ""
    decisions: int = 0
    sim_seconds: float = 0.0
    goals_reached: int = 0
    metrics: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return asdict(self)


class Reasoners:
    """Parent-side reasoner service: resolves frame references, calls the backend, validates."""

    def __init__(self, backend, frames: dict, truth: dict, index: dict):
        self.backend, self.frames, self.truth, self.index = backend, frames, truth, index

    def __call__(self, key: str, kind: str, payload: dict) -> dict:
        b = self.index[key]
        refs = payload.get("frames", [])
        if not isinstance(refs, list) or not all(isinstance(r, int) for r in refs):
            raise ValueError("payload 'frames' must be a list of request ids (ints)")
        store = self.frames[b]
        missing = [r for r in refs if r not in store]
        if missing:
            raise ValueError(f"no frames for request ids {missing}; known R_0..R_{max(store)}")
        views = [store[r] for r in refs[-12:]]
        if getattr(self.backend, "name", "") == "grounded":
            # keyed by instance and repeat, not by revision: parent and child asked the same
            # question get the same answer, so their rollouts can be compared step by step
            reply = self.backend.answer(kind, payload, views, self.truth[b], self.truth[b]["rng_key"])
        else:
            frames = [Frame(v.request_id, v.time, v.rgb, v.depth, v.segmentation) for v in views]
            reply = self.backend.answer(kind, payload, frames)
        return validate_reply(kind, reply)


def run_batch(items: list[Item], suite: dict, env_config: EnvConfig, executor, revisions: dict,
              reasoner, config: RolloutConfig, evidence: EvidenceLog | None = None,
              progress=None) -> list[Outcome]:
    """Roll out every item to completion; returns one Outcome per item, in order."""
    layouts = {lay["name"]: lay for lay in suite["layouts"]}
    B = len(items)
    env = NavBatch(env_config, [it.instance for it in items], layouts)
    segment = make_segment(env, executor, for_body(env_config.body, env.model, env_config.locomotion))
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(config.seed), i))(
        np.array([hash_seed(it.instance["id"], it.repeat) for it in items], np.uint32))
    carry = segment.init(keys)
    outcomes = [Outcome(it.key, it.digest, it.instance["id"], it.repeat) for it in items]
    frames: list[dict] = [{} for _ in items]
    truth = [{"instance": it.instance, "layout": layouts[it.instance["layout"]],
              "rng_key": f"{it.instance['id']}/r{it.repeat}"} for it in items]
    serve = Reasoners(reasoner, frames, truth, {it.key: b for b, it in enumerate(items)})
    paths = [[np.array(it.instance["start"][:2])] for it in items]
    start = np.array([it.instance["start"] for it in items])
    active = np.ones(B, bool)
    declared = np.zeros(B, bool)
    prev_query: list[str | None] = [None] * B
    encode_cache: dict[str, dict] = {}
    max_seconds = min(config.max_seconds, suite.get("max_sim_seconds", config.max_seconds))
    max_decisions = min(config.max_decisions, suite.get("max_decisions", config.max_decisions))
    dt = C.TICK_S * C.TICKS_PER_DECISION

    def fail(b, status, reason):
        active[b] = False
        outcomes[b].status, outcomes[b].reason = status, reason

    pool = HarnessPool(revisions, decision_timeout_s=config.decision_timeout_s,
                       memory_mb=config.harness_memory_mb)
    try:
        res = pool.reset([(it.key, it.digest, Task(it.instance["id"], it.instance["instruction"],
                                                   suite["version"], dict(it.options))) for it in items], serve)
        state = {}
        for b, it in enumerate(items):
            r = res[it.key]
            if r.ok:
                state[it.key] = r.state
            else:
                fail(b, "failed", f"harness reset failed: {r.error}")
        feedback = [{"stopped": False, "last_action": "", "actions": []} for _ in items]
        pose = start.copy()
        seg, depth, gid = (np.asarray(x) for x in jax.device_get(carry[2]))
        for R in range(max_decisions):
            t = R * dt
            rgb = env.rgb(gid, depth)
            live = np.flatnonzero(active)
            for b in live:
                frames[b][R] = FrameView(R, t, pose[b].copy(), seg[b], rgb[b], depth[b])
            steps = []
            for b in live:
                it = items[b]
                odo = _odometry(start[b], pose[b])
                obs = Observation(R, t, Frame(R, t, rgb[b], depth[b], seg[b]), feedback[b],
                                  {"odometry": odo, "speed": 0.0})
                steps.append((it.key, it.digest, state[it.key], obs))
            results = pool.step(steps, serve) if steps else {}
            queries, refresh, new_query, n_frames = [], np.zeros(B, bool), np.zeros(B, bool), np.ones(B, np.int32)
            for b, it in enumerate(items):
                text = prev_query[b] or ""
                if active[b]:
                    r = results[it.key]
                    outcomes[b].decisions = R + 1
                    if not r.ok:
                        fail(b, "failed", f"harness step failed at R_{R}: {r.error}")
                    else:
                        state[it.key] = r.state
                        h = r.handoff
                        if evidence is not None:
                            evidence.decision(b, R, t, pose[b], rgb[b], h)
                        if h["stop"]:
                            declared[b] = True
                            active[b] = False
                            outcomes[b].status = "completed"
                        text = h["query"]
                        refresh[b], n_frames[b] = h["refresh"], h["vla_frames"]
                        new_query[b] = text != prev_query[b]
                        prev_query[b] = text
                if text not in encode_cache:
                    encode_cache[text] = executor.encode(text)
                queries.append(encode_cache[text])
            if not active.any():
                break
            query = {k: np.stack([q[k] for q in queries]) for k in queries[0]}
            ctx = Context(refresh=refresh, new_query=new_query, n_frames=n_frames)
            was_active = active.copy()
            carry, bd = segment.run(carry, query, ctx, was_active)
            seg, depth, gid = bd.segmentation, bd.depth, bd.gid
            stopped = np.asarray(jax.device_get(carry[1].stopped))
            for b in np.flatnonzero(was_active):
                if not bd.finite[b]:
                    fail(b, "failed", f"physics: non-finite state in the segment after R_{R} "
                                      f"(t={t:.1f}-{t + dt:.1f} s)")
                    continue
                names = [ACTIONS[a] for a in bd.actions[:, b]]
                feedback[b] = {"stopped": bool(stopped[b]), "last_action": names[-1], "actions": names}
                paths[b].extend(bd.poses[:, b, :2])
                pose[b] = bd.poses[-1, b]
                if evidence is not None:
                    evidence.segment(b, R, names, bd.poses[:, b])
                outcomes[b].sim_seconds = t + dt
                if t + dt >= max_seconds - 1e-9:
                    fail(b, "timeout", f"time limit of {max_seconds:.0f} sim-seconds reached")
            if progress is not None:
                progress(R, int(active.sum()))
        for b in np.flatnonzero(active):
            fail(b, "timeout", f"decision limit of {max_decisions} reached")
    finally:
        pool.close()
        env.close()
    for b, it in enumerate(items):
        o = outcomes[b]
        path = np.array(paths[b])
        if o.status != "failed":
            o.metrics = episode_metrics(it.instance, path, bool(declared[b]))
        o.goals_reached = goal_progress(it.instance, path)
        if evidence is not None:
            evidence.outcome(b, o.to_json(), path)
    return outcomes


def _odometry(start, pose):
    """Pose relative to the start, in the start frame: what the robot's odometry reports."""
    dx, dy = pose[0] - start[0], pose[1] - start[1]
    c, s = math.cos(-start[2]), math.sin(-start[2])
    yaw = (pose[2] - start[2] + math.pi) % (2 * math.pi) - math.pi
    return [float(c * dx - s * dy), float(s * dx + c * dy), float(yaw)]


def hash_seed(instance_id: str, repeat: int) -> int:
    import zlib
    return zlib.crc32(f"{instance_id}/{repeat}".encode()) & 0x7FFFFFFF
