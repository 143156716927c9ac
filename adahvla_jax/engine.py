"""The rollout engine: a Python loop over decision boundaries, one jitted segment between them.

A batch holds (candidate, instance, repeat) triples, so several harness revisions are scored in one
batch. At each boundary every unfinished instance's harness revision (in its sandboxed worker) reads
its observation and returns a Handoff; the engine encodes the queries into fixed arrays and runs
one segment for the whole batch. A harness failure, a malformed handoff or non-finite physics ends
only that instance, with the reason recorded.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

import jax
import numpy as np

from adahvla_jax.evidence import EvidenceLog
from executors.base import Context
from harness.api import Task
from harness.reasoners.base import is_privileged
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
    sandbox: str = "auto"  # harness worker isolation: "auto" | "bwrap" | "weak" (harness.isolation)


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

    def __init__(self, backend, frames: list, truth: list, keys: list, index: dict):
        self.backend, self.frames, self.truth, self.keys, self.index = backend, frames, truth, keys, index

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
        if is_privileged(self.backend):  # the oracle: ceilings only
            reply = self.backend.answer(kind, payload, views, self.keys[b], truth=self.truth[b])
        else:  # what the harness chose to show, and nothing of the instance or the true pose
            reply = self.backend.answer(kind, payload, [replace(v, pose=None) for v in views], self.keys[b])
        return validate_reply(kind, reply)


def make_world(suite: dict, env_config, instances: list[dict], executor):
    """The world a suite runs in: the Panda table top for arena-lh-*, else navigation."""
    if suite["version"].startswith("arena-lh"):
        from adahvla_jax.arm_world import ArmWorld
        return ArmWorld(suite, env_config, instances, executor)
    from adahvla_jax.nav_world import NavWorld
    return NavWorld(suite, env_config, instances, executor)


def run_batch(items: list[Item], suite: dict, env_config, executor, revisions: dict,
              reasoner, config: RolloutConfig, evidence: EvidenceLog | None = None,
              progress=None) -> list[Outcome]:
    """Roll out every item to completion; returns one Outcome per item, in order."""
    B = len(items)
    pads = items[-1:] * padding(env_config.backend, B)  # never active: see padding()
    world = make_world(suite, env_config, [it.instance for it in items + pads], executor)
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(config.seed), i))(
        np.array([hash_seed(it.instance["id"], it.repeat) for it in items + pads], np.uint32))
    carry = world.init(keys)
    outcomes = [Outcome(it.key, it.digest, it.instance["id"], it.repeat) for it in items]
    frames: list[dict] = [{} for _ in items]
    truth = [world.truth(b) if is_privileged(reasoner) else None for b in range(B)]
    serve = Reasoners(reasoner, frames, truth, [f"{it.instance['id']}/r{it.repeat}" for it in items],
                      {it.key: b for b, it in enumerate(items)})
    n = B + len(pads)
    active = np.arange(n) < B
    declared = np.zeros(B, bool)
    prev_query: list[str | None] = [None] * B
    encode_cache: dict[str, dict] = {}
    max_seconds = min(config.max_seconds, world.max_seconds)
    max_decisions = min(config.max_decisions, world.max_decisions)
    dt = world.dt

    def encode(text):
        if text not in encode_cache:
            encode_cache[text] = executor.encode(text)
        return encode_cache[text]

    def fail(b, status, reason):
        active[b] = False
        outcomes[b].status, outcomes[b].reason = status, reason

    pool = HarnessPool(revisions, decision_timeout_s=config.decision_timeout_s,
                       memory_mb=config.harness_memory_mb, sandbox=config.sandbox)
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
        for R in range(max_decisions):
            t = R * dt
            live = np.flatnonzero(active)
            views = world.views(R, t, live)
            steps = []
            for b in live:
                frames[b][R] = views[b]
                it = items[b]
                steps.append((it.key, it.digest, state[it.key], world.observation(b, views[b])))
            results = pool.step(steps, serve) if steps else {}
            queries, refresh, new_query, n_frames = [], np.zeros(n, bool), np.zeros(n, bool), np.ones(n, np.int32)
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
                            evidence.decision(b, R, t, world.pose_record(b), views[b].rgb, h)
                        if h["stop"]:
                            declared[b] = True
                            active[b] = False
                            outcomes[b].status = "completed"
                        text = h["query"]
                        refresh[b], n_frames[b] = h["refresh"], h["vla_frames"]
                        new_query[b] = text != prev_query[b]
                        prev_query[b] = text
                queries.append(encode(text))
            queries += [encode("")] * len(pads)
            if not active.any():
                break
            query = {k: np.stack([q[k] for q in queries]) for k in queries[0]}
            ctx = Context(refresh=refresh, new_query=new_query, n_frames=n_frames)
            was_active = active.copy()
            carry, finite, records = world.run(carry, query, ctx, was_active)
            for b in np.flatnonzero(was_active):
                if not finite[b]:
                    fail(b, "failed", f"physics: non-finite or diverged state in the segment after R_{R} "
                                      f"(t={t:.1f}-{t + dt:.1f} s)")
                    continue
                if evidence is not None:
                    evidence.segment(b, R, *records[b])
                outcomes[b].sim_seconds = t + dt
                if t + dt >= max_seconds - 1e-9:
                    fail(b, "timeout", f"time limit of {max_seconds:.0f} sim-seconds reached")
            if progress is not None:
                progress(R, int(active.sum()))
        for b in np.flatnonzero(active):
            fail(b, "timeout", f"decision limit of {max_decisions} reached")
    finally:
        pool.close()
        world.close()
    for b, it in enumerate(items):
        o = outcomes[b]
        o.metrics, o.goals_reached, path = world.outcome(b, bool(declared[b]), o.status == "failed")
        if evidence is not None:
            evidence.outcome(b, o.to_json(), path)
    return outcomes


def padding(backend: str, B: int) -> int:
    """Inactive copies to add so that the C-engine batch is a multiple of 64. XLA's CPU kernels
    depend on the batch size: elementwise loops run in vector tiles (16 float32 wide here) with a
    scalar tail, and a matmul picks its blocking from the row count; an instance on another code
    path comes out a few ULPs apart, and a long rollout amplifies that into another outcome. At
    multiples of 64, the shipped executors (procedural and the tiny VLA head) give every instance
    bit for bit the same rollout at any batch size (checked at 64 to 256 on the CI CPU), so a
    rollout does not depend on what else shares its batch. The padding costs only executor
    arithmetic (about 7 % of the Go2 engine's speed at B=16): the C engine never steps it."""
    return (-B) % 64 if backend == "mujoco" else 0


def hash_seed(instance_id: str, repeat: int) -> int:
    import zlib
    return zlib.crc32(f"{instance_id}/{repeat}".encode()) & 0x7FFFFFFF
