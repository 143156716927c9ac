"""The full engine (``adahvla_jax.engine.run_batch``) with the harness and the reasoner in the loop.

run_batch is called unchanged; only its collaborators are wrapped with clocks for the duration of
the call (the navigation world's ``make_segment``, ``HarnessPool``, the reasoner's ``answer``,
``NavBatch.rgb``), so the per-boundary split below is measured on the real decision loop:

- segment_s: segment.run (physics + executor + sensors + transfers, see the segment breakdown)
- harness_reasoner_s: pool.step (harness revision in its worker + the reasoner it asks, + IPC)
- reasoner_s: time inside the reasoner's answer (parent side; overlaps harness_reasoner_s)
- rgb_s: the boundary RGB image for the harness
- other_s_derived: the rest of the engine loop (observations, encoding, bookkeeping)
"""

from __future__ import annotations

import contextlib

from bench.common import now


class _Clock:
    def __init__(self):
        self.segment, self.harness, self.reasoner, self.rgb, self.reset = [], [], [], [], 0.0
        self.active_steps = 0
        self.t_loop0 = self.t_loop1 = None


def _timed_pool(base, clock):
    class TimedPool(base):
        def reset(self, *a, **k):
            t = now()
            try:
                return super().reset(*a, **k)
            finally:
                clock.reset += now() - t
                clock.t_loop0 = now()

        def step(self, *a, **k):
            t = now()
            try:
                return super().step(*a, **k)
            finally:
                clock.harness.append(now() - t)
    return TimedPool


class _TimedSegment:
    def __init__(self, inner, clock, steps_per_segment):
        self.inner, self.clock, self.steps = inner, clock, steps_per_segment

    def init(self, seed):
        return self.inner.init(seed)

    def run(self, carry, query, ctx, active):
        t = now()
        out = self.inner.run(carry, query, ctx, active)
        self.clock.segment.append(now() - t)
        self.clock.active_steps += int(active.sum()) * self.steps
        self.clock.t_loop1 = now()
        return out


@contextlib.contextmanager
def _instrumented(engine, clock, reasoner):
    from adahvla_jax.worlds.navigation import program as nav_world
    from envs_mjx.go2 import constants as C
    real_make, real_pool, real_answer = nav_world.make_segment, engine.HarnessPool, reasoner.answer

    def make_segment(env, executor, loco):
        real_rgb = env.rgb

        def rgb(*a):
            t = now()
            try:
                return real_rgb(*a)
            finally:
                clock.rgb.append(now() - t)
        env.rgb = rgb
        return _TimedSegment(real_make(env, executor, loco), clock,
                             C.TICKS_PER_DECISION * env.steps_per_tick * env.nsub)

    def answer(*a, **k):
        t = now()
        try:
            return real_answer(*a, **k)
        finally:
            clock.reasoner.append(now() - t)  # list.append is atomic: serve threads may overlap
    nav_world.make_segment, engine.HarnessPool, reasoner.answer = make_segment, _timed_pool(real_pool, clock), answer
    try:
        yield
    finally:
        nav_world.make_segment, engine.HarnessPool = real_make, real_pool
        del reasoner.answer


def measure(backend: str, body: str, batch: int, max_decisions: int = 4, harness: str = "initial") -> dict:
    from adahvla_jax import engine
    from adahvla_jax.config import EnvConfig, EvalConfig, RolloutConfig
    from adahvla_jax.engine import Item
    from adahvla_jax.evaluate import build_run
    from harness.sandbox import revision_digest

    run = build_run(EvalConfig(env=EnvConfig(body=body, backend=backend)))
    suite, executor, reasoner, cfg = run.suite, run.executor, run.reasoner, run.config.env
    pool = suite["instances"]
    path = run.harness(harness)
    digest = revision_digest(path.read_text())
    items = [Item(f"{digest[:12]}/{pool[b % len(pool)]['id']}/r{b // len(pool)}", digest, pool[b % len(pool)],
                  b // len(pool)) for b in range(batch)]
    clock = _Clock()
    rollout = RolloutConfig(repeats=1, max_decisions=max_decisions, decision_timeout_s=60.0)
    t = now()
    with _instrumented(engine, clock, reasoner):
        outcomes = engine.run_batch(items, suite, cfg, executor, {digest: str(path)}, reasoner, rollout)
    total = now() - t
    n = len(clock.segment)
    loop = (clock.t_loop1 or now()) - (clock.t_loop0 or t)
    seg, har, rsn, rgb = (sum(x) for x in (clock.segment, clock.harness, clock.reasoner, clock.rgb))
    status = {}
    for o in outcomes:
        status[o.status] = status.get(o.status, 0) + 1
    failed = [o.reason for o in outcomes if o.status == "failed"][:3]
    per = lambda x: x / max(n, 1)  # noqa: E731
    return {
        "harness": harness, "reasoner": run.config.harness.reasoner, "max_decisions": max_decisions, "boundaries": n,
        "wall_s": total, "setup_s_derived": (clock.t_loop0 or t) - t - clock.reset, "harness_reset_s": clock.reset,
        "loop_s": loop, "steps_per_s": clock.active_steps / loop if loop > 0 else None,
        "steps_per_s_segments_only": clock.active_steps / seg if seg > 0 else None,
        "per_boundary": {"segment_s": per(seg), "harness_reasoner_s": per(har), "reasoner_s": per(rsn),
                         "rgb_s": per(rgb), "other_s_derived": per(loop - seg - har - rgb),
                         "first_segment_s": clock.segment[0] if n else None,
                         "steady_segment_s": sum(clock.segment[1:]) / (n - 1) if n > 1 else None},
        "harness_reasoner_per_instance_boundary_s": har / max(n, 1) / batch,
        "outcomes": status, "failure_reasons": failed,
    }
