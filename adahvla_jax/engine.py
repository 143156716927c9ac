"""The rollout engine: a Python loop over decision boundaries, one jitted segment between them.

A batch holds (candidate, instance, repeat) triples, so several harness revisions are scored in one
batch. At each boundary every unfinished instance's harness revision (in its sandboxed worker) reads
its observation and returns a Handoff; the engine encodes the queries into fixed arrays and runs
one segment for the whole batch. A harness failure, a malformed handoff or non-finite physics ends
only that instance, with the reason recorded.
"""

from __future__ import annotations

import time
from collections import defaultdict
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import jax
import numpy as np

from adahvla_jax.attribution import Shadows
from adahvla_jax.evidence import EvidenceLog
from adahvla_jax.follow import Followers, can_follow, fork_rows
from adahvla_jax.interrupt import check as check_interrupt
from adahvla_jax.reasoner_service import Reasoners
from adahvla_jax.replay import Replays, RowLog
from adahvla_jax.worlds.boundary_frames import wants_rendered_frames
from envs_mjx.render.cameras import REASONER_SIZE
from executors.base import Context
from harness.api import Task
from harness.reasoners.base import is_privileged
from harness.sandbox import HarnessPool

EVIDENCE_SIZE = REASONER_SIZE  # rendered evidence frames: what a real VLM is shown (drawn once for both)
EVIDENCE_FRAMES = ("raycast", "rendered")


def default_evidence_frames() -> str:
    """Rendered evidence frames where JAX has an accelerator; the ray-cast on a CPU host, where a
    320x240 frame costs 0.2-0.35 s in navigation and 2-3 s on the table top (docs/rendering.md,
    "Reasoner and evidence frames")."""
    return "raycast" if jax.default_backend() == "cpu" else "rendered"


@dataclass
class Item:
    """One rollout: a harness revision (by digest) on one instance, one draw (seed, repeat): the
    draw keys every stochastic source that is not part of the instance (physics, executor, the
    reasoner's misjudgements), so two draws are independent and one draw replays exactly. ``seed``
    (None: the config's) and ``reasoner`` override the batch's for this rollout (several seeds or
    restarts share one batch)."""

    key: str
    digest: str
    instance: dict
    repeat: int
    options: dict = field(default_factory=dict)
    seed: int | None = None
    reasoner: Any = None
    shadow: str | None = None  # a parent revision's digest, stepped beside it (adahvla_jax.attribution)
    base: str | None = None  # the key of this batch's rollout of that parent on the same draw: followed (adahvla_jax.follow)
    shadow_record: dict | None = None  # that parent's own rollout on this draw, recorded: the shadow (attribution.recorded)
    replay: str | None = None  # that rollout's recorded rows (a file): replayed until it decides otherwise (adahvla_jax.replay)


@dataclass
class Outcome:
    key: str
    digest: str
    instance_id: str
    repeat: int
    seed: int = 0  # with repeat, the draw (adahvla_jax.stats)
    status: str = "running"  # completed | timeout | failed
    reason: str = ""
    decisions: int = 0
    sim_seconds: float = 0.0
    goals_reached: int = 0
    metrics: dict = field(default_factory=dict)
    reasoner_unavailable: int = 0  # asks the reasoner could not answer (ReasonerError from the backend)
    divergence: dict | None = None  # with a shadow parent: where the decisions first differed (attribution)
    followed: int = 0  # boundaries it followed its parent's rollout, not stepped itself (adahvla_jax.follow)

    def to_json(self) -> dict:
        return asdict(self)


def make_world(suite: dict, env_config, instances: list[dict], executor):
    """The world program of the suite's world (adahvla_jax.worlds) for this batch."""
    from adahvla_jax.worlds import get_world, load, with_camera
    world = get_world(suite["world"])
    return load(world.program)(suite, with_camera(env_config, world), instances, executor)


class Batch:
    """One batch of rollouts, stepped boundary by boundary: ``decide`` asks every live instance's
    harness revision for its Handoff, ``advance`` runs the world's segment to the next boundary."""

    def __init__(self, items: list[Item], suite: dict, env_config, executor, revisions: dict,
                 reasoner, config, evidence: EvidenceLog | None = None):
        items = [it if it.seed is not None else replace(it, seed=config.seed) for it in items]
        self.items, self.executor, self.evidence, self.config = items, executor, evidence, config
        self.timing: dict[str, float] = defaultdict(float)  # seconds by part of the loop (results["timing"])
        t0 = time.perf_counter()
        B = self.B = len(items)
        self.pads = items[-1:] * padding(env_config.backend, B)  # never active: see padding()
        self.world = make_world(suite, env_config, [it.instance for it in items + self.pads], executor)
        seeds = np.array([it.seed for it in items + self.pads], np.uint32)
        keys = jax.vmap(lambda s, i: jax.random.fold_in(jax.random.PRNGKey(s), i))(
            seeds, np.array([hash_seed(it.instance["id"], it.repeat) for it in items + self.pads], np.uint32))
        self.carry = self.world.init(keys)
        self.outcomes = [Outcome(it.key, it.digest, it.instance["id"], it.repeat, it.seed) for it in items]
        self.frames: list[dict] = [{} for _ in items]
        backends = [reasoner if it.reasoner is None else it.reasoner for it in items]
        truth = [self.world.truth(b) if is_privileged(backends[b]) else None for b in range(B)]
        rendered = getattr(self.world, "rendered", None)  # a world without a renderer keeps its ray-cast
        render = rendered.render if rendered is not None else None
        # evidence frames: the boundary view (the ray-cast), or lit RGB at the reasoner's size
        kind = config.evidence_frames or default_evidence_frames()
        self.evidence_render = render if evidence is not None and kind == "rendered" else None
        if rendered is not None:  # boundary states are kept only where something will be drawn from them
            rendered.wanted = self.evidence_render is not None or any(wants_rendered_frames(b) for b in backends)
        forkable = can_follow(self.world, env_config, rendered)
        self.follow = Followers(items, getattr(config, "follow", True) and forkable)
        self.replay = Replays(items, self.world, self.carry, getattr(config, "follow", True) and forkable, self.follow.base)
        self.rows = (RowLog(items, evidence.dirs) if evidence is not None and forkable
                     and getattr(config, "record_rows", False) else None)
        self.shadows = Shadows(items, {c: items[p].key for c, p in self.follow.base.items()})
        self.serve = Reasoners(backends, self.frames, truth, [draw_key(it) for it in items],
                               {**{it.key: b for b, it in enumerate(items)},
                                **{k: b for b, k in self.shadows.own.items()}}, render)
        self.serve.record = {it.key for it in items} | set(self.shadows.own.values())  # what each asks: evidence, shadows
        n = B + len(self.pads)
        self.active = np.arange(n) < B
        self.active[list(self.follow.base)] = False  # dormant: stepped only once they wake
        self.active[list(self.replay.rows)] = False  # replaying: likewise
        self.declared = np.zeros(B, bool)
        self.prev_query: list[str | None] = [None] * B
        self.state: dict = {}
        self._encoded: dict[str, dict] = {}
        self.max_seconds = min(config.max_seconds, self.world.max_seconds)
        self.max_decisions = min(config.max_decisions, self.world.max_decisions)
        self.pool = HarnessPool(revisions, decision_timeout_s=config.decision_timeout_s,
                                memory_mb=config.harness_memory_mb, sandbox=config.sandbox, concurrency=config.harness_concurrency)
        self._pending = None
        if self.rows is not None:
            self.rows.capture(self.world, self.carry, self.sources(self.active, self.follow.base,
                                                                  {c: self.replay.blob(c, 0) for c in self.replay.rows}))
        self.timing["build (world, batch, initial state)"] += time.perf_counter() - t0

    def sources(self, active, followers: dict, replayed: dict) -> dict:
        """Each running row's recorded blob (RowLog.capture): its own row (the ``active`` ones),
        its base's ({child: base}), or the blob it replays ({row: blob})."""
        return {**{b: None for b in np.flatnonzero(active[:self.B])}, **followers, **replayed}

    @contextmanager
    def clock(self, part: str):
        t = time.perf_counter()
        try:
            yield
        finally:
            self.timing[part] += time.perf_counter() - t

    def encode(self, text: str, digest: str | None = None) -> dict:
        """The executor's encoding of a query, cached; the time it takes counts in the wall share of
        the candidate whose query it is (the parsing is linear and capped; this bounds it per candidate)."""
        if text not in self._encoded:
            t = time.perf_counter()
            self._encoded[text] = self.executor.encode(text)
            if digest is not None:
                self.pool.charge(digest, time.perf_counter() - t)
        return self._encoded[text]

    def fail(self, b: int, status: str, reason: str) -> None:
        self.active[b] = False
        self.shadows.stop(b)
        self.outcomes[b].status, self.outcomes[b].reason = status, reason

    def reset(self, suite_version: str) -> None:
        with self.clock("harness (workers, reasoner)"):
            tasks = {b: Task(it.instance["id"], it.instance["instruction"], suite_version, dict(it.options))
                     for b, it in enumerate(self.items)}
            res = self.pool.reset([(it.key, it.digest, tasks[b]) for b, it in enumerate(self.items)]
                                  + self.shadows.resets(tasks), self.serve)
        if self.serve.fatal is not None:
            raise self.serve.fatal
        self.shadows.on_reset(res)
        for b, it in enumerate(self.items):
            r = res[it.key]
            if r.ok:
                self.state[it.key] = r.state
            else:
                self.fail(b, "failed", f"harness reset failed: {r.error}")
        self.follow.drop([c for c in self.follow.base if self.outcomes[c].status != "running"])
        for _, c in self.follow.ended(self.active):  # its base could not start: it runs on its own
            self.active[c] = True

    def decide(self, R: int) -> bool:
        """Every live instance's Handoff at boundary R; False when no instance is left running."""
        t, n = R * self.world.dt, len(self.active)
        live = np.flatnonzero(self.active)
        seen = np.flatnonzero(self.active | np.isin(np.arange(n), list(self.replay.rows)))  # replaying rows see their own
        with self.clock("frames (boundary views)"):
            views = self.world.views(R, t, seen)
        steps, observed = [], {}
        for b in seen:
            self.frames[b][R] = views[b]
            it = self.items[b]
            observed[b] = self.world.observation(b, views[b])
            steps.append((it.key, it.digest, self.state[it.key], observed[b]))
        following = dict(self.follow.base)  # dormant children: they see their base's boundary
        for c, p in following.items():
            self.frames[c][R] = views[p]
            it = self.items[c]
            steps.append((it.key, it.digest, self.state[it.key], observed[p]))
        steps += self.shadows.steps(observed)
        with self.clock("harness (workers, reasoner)"):
            self.serve.prepare(views)
            results = self.pool.step(steps, self.serve) if steps else {}
        if self.serve.fatal is not None:
            raise self.serve.fatal
        asks, self.serve.asked = self.serve.asked, {}
        replies, self.serve.replied = self.serve.replied, {}
        shown = {b: views[b].rgb for b in seen}  # the evidence's frames
        if self.evidence_render is not None:
            with self.clock("evidence"):
                shown.update(zip(live, self.evidence_render([(b, R) for b in live], EVIDENCE_SIZE)))
        shown.update({c: shown[p] for c, p in following.items()})
        observed.update({c: observed[p] for c, p in following.items()})  # what each row's harness saw
        self.wake(self.follow.wakes(results, self.items))  # they decide otherwise now: from here on their own
        self.resume(R, self.replay.wakes(R, results, self.items))
        queries, refresh, new_query, n_frames = [], np.zeros(n, bool), np.zeros(n, bool), np.ones(n, np.int32)
        for b, it in enumerate(self.items):
            text = self.prev_query[b] or ""
            if self.active[b]:
                r = results[it.key]
                self.outcomes[b].decisions = R + 1
                if not r.ok:
                    self.fail(b, "failed", f"harness step failed at R_{R}: {r.error}")
                else:
                    self.state[it.key] = r.state
                    h = r.handoff
                    self.shadows.compare(b, R, h, results, asks)
                    if self.evidence is not None:
                        with self.clock("evidence"):
                            self.evidence.decision(b, R, t, self.world.pose_record(b), shown[b], h, asks.get(it.key),
                                                  replies.get(it.key), observed[b].executor_feedback)
                    if h["stop"]:
                        self.declared[b] = True
                        self.active[b] = False
                        self.shadows.stop(b)
                        self.outcomes[b].status = "completed"
                    if self.rows is not None:
                        self.rows.decided(b, R, h)
                    text = h["query"]
                    refresh[b], n_frames[b] = h["refresh"], h["vla_frames"]
                    new_query[b] = text != self.prev_query[b]
                    self.prev_query[b] = text
            elif b in self.follow.base or b in self.replay.rows:  # dormant: it decided as its base (or record) did
                p, h = self.follow.base.get(b, b), results[it.key].handoff
                if self.rows is not None:
                    self.rows.decided(b, R, h)
                self.state[it.key] = results[it.key].state
                self.outcomes[b].decisions = self.outcomes[b].followed = R + 1
                self.shadows.compare(b, R, h, results, asks)
                if self.evidence is not None:
                    with self.clock("evidence"):
                        self.evidence.decision(b, R, t, self.world.pose_record(p), shown[b], h, asks.get(it.key),
                                              replies.get(it.key), observed[b].executor_feedback)
                text = self.prev_query[b] = h["query"]
            queries.append(self.encode(text, it.digest))
        queries += [self.encode("")] * len(self.pads)
        query = {k: np.stack([q[k] for q in queries]) for k in queries[0]}
        self._pending = (query, Context(refresh=refresh, new_query=new_query, n_frames=n_frames))
        return bool(self.active.any()) or bool(self.replay.rows)

    def advance(self, R: int) -> None:
        """Run the segment from boundary R to R+1 for the instances still running."""
        t, dt = R * self.world.dt, self.world.dt
        query, ctx = self._pending
        was_active = self.active.copy()
        followers, replaying = dict(self.follow.base), list(self.replay.rows)
        if was_active.any():
            with self.clock("first segment (compile + run)" if R == 0 else "segments"):
                self.carry, finite, records = self.world.run(self.carry, query, ctx, was_active)
        else:  # every running row replays a record: no segment to run, so the world's arrays are
            # still those the last boundary's views show; the records go into copies
            finite, records = np.zeros(len(was_active), bool), {}
            self.replay.detach(self.world)
        # a world whose segment checks the executor's output names the instances it failed
        fault = getattr(self.world, "executor_fault", None)
        broken = getattr(self.executor, "fault_reason", None)  # a policy faulty for every instance (its output)
        for b in np.flatnonzero(was_active):
            if not finite[b]:
                what = ((f"executor: {broken} (at R_{R})" if broken else
                         f"executor: non-finite output at R_{R} from {self.executor.name!r}")
                        if fault is not None and fault[b] else
                        f"physics: non-finite or diverged state in the segment after R_{R}")
                self.fail(b, "failed", f"{what} (t={t:.1f}-{t + dt:.1f} s)")
                continue
            if self.evidence is not None:
                with self.clock("evidence"):
                    self.evidence.segment(b, R, *records[b])
            self.outcomes[b].sim_seconds = t + dt
            if t + dt >= self.max_seconds - 1e-9:
                self.fail(b, "timeout", f"time limit of {self.max_seconds:.0f} sim-seconds reached")
        for c, p in self.follow.base.items():  # dormant: its base's segment was its own
            if finite[p]:
                self.outcomes[c].sim_seconds = self.outcomes[p].sim_seconds
                if self.evidence is not None:
                    with self.clock("evidence"):
                        self.evidence.segment(c, R, *records[p])
        ended = self.follow.ended(self.active)  # its base's rollout ended in the segment: so did its own
        self.carry = fork_rows(self.world, self.carry, ended)
        for p, c in ended:
            self.fail(c, self.outcomes[p].status, self.outcomes[p].reason)
        replayed = {c: self.replayed(c, R, t + dt) for c in replaying}
        if self.rows is not None:
            with self.clock("rows (recorded, replayed)"):
                self.rows.capture(self.world, self.carry, self.sources(was_active, followers, replayed), records,
                                  {b: (self.outcomes[b].status, self.outcomes[b].reason)
                                   for b in np.flatnonzero(was_active[:self.B]) if self.outcomes[b].status != "running"})

    def replayed(self, c: int, R: int, end_time: float) -> bytes:
        """Replaying row c after segment R: its world row, sim time and evidence the record's; it
        ends where the recorded rollout ended. Returns the record's blob."""
        with self.clock("rows (recorded, replayed)"):
            blob, seg, end = self.replay.advance(self.world, c, R)
        if seg is not None:
            self.outcomes[c].sim_seconds = end_time
            if self.evidence is not None:
                with self.clock("evidence"):
                    self.evidence.segment(c, R, *seg)
        if end is not None:
            self.fail(c, *end)
        return blob

    def resume(self, R: int, rows: list[int]) -> None:
        """Replaying rows that decide otherwise at R: the recorded carry rows restored, they run."""
        if rows:
            with self.clock("rows (recorded, replayed)"):
                self.carry = self.replay.restore(self.world, self.carry, rows, R)
            self.active[rows] = True

    def wake(self, pairs: list[tuple[int, int]]) -> None:
        """(base, child) rows: the base's row copied into the child's, which runs from here on."""
        if pairs:
            with self.clock("segments"):
                self.carry = fork_rows(self.world, self.carry, pairs)
            self.active[[c for _, c in pairs]] = True

    def running(self) -> int:
        """Rollouts not yet ended: the live ones and the dormant children that follow them."""
        return int(self.active.sum()) + len(self.follow.base) + len(self.replay.rows)

    def finish(self) -> list[Outcome]:
        self.wake(self.follow.release())  # their bases reached the decision limit: so do they
        self.active[list(self.replay.rows)] = True  # likewise their records (the world rows are theirs)
        self.replay.rows.clear()
        for b in np.flatnonzero(self.active[:self.B]):
            self.fail(b, "timeout", f"decision limit of {self.max_decisions} reached")
        self.pool.close()
        for b, o in enumerate(self.outcomes):
            o.metrics, o.goals_reached, path = self.world.outcome(b, bool(self.declared[b]), o.status == "failed")
            self.serve.note_unavailable(b, o)
            o.divergence = self.shadows.outcome(b)
            if self.evidence is not None:
                with self.clock("evidence"):
                    self.evidence.outcome(b, o.to_json(), path)
            if self.rows is not None:
                with self.clock("rows (recorded, replayed)"):
                    self.rows.write(b)
        return self.outcomes

    def close(self) -> None:
        self.pool.close()
        if self.rows is not None:
            self.rows.close()
        self.world.close()


def run_batch(items: list[Item], suite: dict, env_config, executor, revisions: dict,
              reasoner, config, evidence: EvidenceLog | None = None,
              progress=None, timing: dict | None = None) -> list[Outcome]:
    """Roll out every item to completion; returns one Outcome per item, in order. ``timing``, if
    given, receives the seconds spent per part of the loop."""
    batch = Batch(items, suite, env_config, executor, revisions, reasoner, config, evidence)
    try:
        batch.reset(suite["version"])
        for R in range(batch.max_decisions):
            if not batch.decide(R):
                break
            batch.advance(R)
            check_interrupt()  # a Ctrl-C that a callback dropped (adahvla_jax.interrupt)
            if progress is not None:
                progress(R, batch.running())
        return batch.finish()
    finally:
        batch.close()
        if timing is not None:
            timing.update({k: round(v, 3) for k, v in batch.timing.items()})


def padding(backend: str, B: int) -> int:
    """Inactive copies to add so that the C-engine batch is a multiple of 64. XLA's CPU kernels
    depend on the batch size: elementwise loops run in vector tiles (16 float32 wide here) with a
    scalar tail, and a matmul picks its blocking from the row count; an instance on another code
    path comes out a few ULPs apart, and a long rollout amplifies that into another outcome. At
    multiples of 64, the shipped navigation executors give every instance bit for bit the same
    rollout at any batch size (checked at 64 to 320), so a rollout does not depend on what else
    shares its batch; the table top's executor and IK differ above 128 rows even at multiples of
    64, so its segment calls them on 64 rows at a time (adahvla_jax.worlds.tabletop.segment.CHUNK).
    The padding costs only executor arithmetic (about 7 % of the Go2 engine's speed at B=16): the
    C engine never steps it.

    On an accelerator the MJX batch is rounded up to a power of two (at least 16) instead: every
    batch size is a program of its own (10-30 s to compile), and adaptation scores batches of
    every size; with buckets a handful of programs serve a whole run, and the persistent
    compilation cache serves the next run. The GPU runs the idle rows in parallel with the rest.
    MJX on a CPU is not padded (it pays for every row)."""
    if backend == "mujoco":
        return (-B) % 64
    if jax.default_backend() == "cpu":
        return 0
    return max(16, 1 << (B - 1).bit_length()) - B


def draw_key(it: Item) -> str:
    """The rollout's name for its reasoner: a stand-in draws its misjudgements from it, so repeats
    and seeds of one instance err independently and the same view within a rollout errs alike."""
    return f"{it.instance['id']}/s{it.seed}/r{it.repeat}"


def hash_seed(instance_id: str, repeat: int) -> int:
    import zlib
    return zlib.crc32(f"{instance_id}/{repeat}".encode()) & 0x7FFFFFFF
