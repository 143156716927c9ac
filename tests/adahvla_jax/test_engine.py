"""The rollout engine: faults stay with their own instance, several revisions share a batch, and
a new harness revision never recompiles the segment."""

import math
from pathlib import Path

import numpy as np
import pytest

from adahvla_jax.worlds import get_world, load_suite
from adahvla_jax.worlds import programs as segment
from adahvla_jax.config import EnvConfig, RolloutConfig
from adahvla_jax.engine import Item, run_batch
from executors.navila_procedural import NavilaConfig, NavilaProcedural
from harness.reasoners.oracle import OracleReasoner
from harness.sandbox import revision_digest

GOOD = get_world("navigation").harnesses["initial"]
BAD = {
    "raises": "from harness.api import API_VERSION, Handoff\n"
              "def reset(task, reasoner):\n    return 0\n"
              "def step(state, obs, reasoner):\n    raise RuntimeError('boom in step')\n",
    "garbage": "from harness.api import API_VERSION\n"
               "def reset(task, reasoner):\n    return 0\n"
               "def step(state, obs, reasoner):\n    return {'query': 'walk'}\n",
    "hangs": "from harness.api import API_VERSION, Handoff\n"
             "def reset(task, reasoner):\n    return 0\n"
             "def step(state, obs, reasoner):\n"
             "    while obs.request_id >= 1:\n        pass\n"
             "    return Handoff(query='walk to the red sofa', state=state)\n",
}


def _setup(width=16, height=12):
    suite = load_suite("navila-lh")
    ex = NavilaProcedural(NavilaConfig(width=width, height=height, noise=0.0))
    return suite, ex, EnvConfig(width=width, height=height)


def _items(suite, revs, n=2, repeat=0):
    insts = [i for i in suite["instances"] if i["id"] in suite["splits"]["test"]][:n]
    return [Item(f"{d[:8]}/{i['id']}/r{repeat}", d, i, repeat) for d in revs for i in insts]


def _revisions(tmp_path, names):
    revs = {}
    for name in names:
        if name == "initial":
            path = GOOD
        else:
            path = tmp_path / f"{name}.py"
            path.write_text(BAD[name])
        revs[revision_digest(path.read_text())] = str(path)
    return revs


def test_failing_harnesses_fail_only_their_own_instances(tmp_path):
    suite, ex, env = _setup()
    revs = _revisions(tmp_path, ["initial", "raises", "garbage", "hangs"])
    items = _items(suite, list(revs))
    out = run_batch(items, suite, env, ex, revs, OracleReasoner(0.0),
                    RolloutConfig(max_decisions=4, decision_timeout_s=2.0))
    by_rev = {}
    for it, o in zip(items, out):
        by_rev.setdefault(it.digest, []).append(o)
    digest = {Path(p).stem: d for d, p in revs.items()}
    good = by_rev[digest["initial_nav"]]
    assert all(o.status == "timeout" and o.decisions == 4 and o.metrics for o in good)
    assert all("boom in step" in o.reason for o in by_rev[digest["raises"]])
    assert all("Handoff" in o.reason for o in by_rev[digest["garbage"]])
    hung = by_rev[digest["hangs"]]
    # stopped at R_1 by its step timeout or, on a loaded host, by its wall share running out first
    assert all(o.status == "failed" and ("timeout" in o.reason or "budget:" in o.reason) and "R_1" in o.reason
               for o in hung)
    assert all(o.reason.startswith("harness step failed") for o in hung)


def test_non_finite_physics_fails_that_instance_only(tmp_path):
    suite, ex, env = _setup()
    revs = _revisions(tmp_path, ["initial"])
    items = _items(suite, list(revs))
    items[1].instance = dict(items[1].instance, start=[math.nan, 1.0, 0.0])
    out = run_batch(items, suite, env, ex, revs, OracleReasoner(0.0), RolloutConfig(max_decisions=3))
    assert out[0].status == "timeout" and out[0].metrics
    assert out[1].status == "failed" and out[1].reason.startswith("physics")


def test_mixed_revisions_in_one_batch_equal_separate_batches(tmp_path):
    suite, ex, env = _setup()
    single = get_world("navigation").harnesses["single-vla"]
    revs = {revision_digest(GOOD.read_text()): str(GOOD), revision_digest(single.read_text()): str(single)}
    cfg = RolloutConfig(max_decisions=12)
    mixed = run_batch(_items(suite, list(revs)), suite, env, ex, revs, OracleReasoner(0.2), cfg)
    alone = []
    for d in revs:
        alone += run_batch(_items(suite, [d]), suite, env, ex, {d: revs[d]}, OracleReasoner(0.2), cfg)
    strip = lambda o: (o.key, o.status, o.decisions, o.metrics)  # noqa: E731
    assert [strip(o) for o in mixed] == [strip(o) for o in alone]


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["mujoco", "mjx"])
def test_another_harness_revision_does_not_recompile(tmp_path, backend):
    suite, ex, env = _setup()
    env = EnvConfig(width=16, height=12, backend=backend)
    changed = tmp_path / "changed.py"
    changed.write_text(GOOD.read_text().replace("vla_frames: int = 4", "vla_frames: int = 2"))
    first = {revision_digest(GOOD.read_text()): str(GOOD)}
    second = {revision_digest(changed.read_text()): str(changed)}
    cfg = RolloutConfig(max_decisions=2)
    before = set(segment._PROGRAMS)
    run_batch(_items(suite, list(first)), suite, env, ex, first, OracleReasoner(), cfg)
    traces = segment.TRACES["count"]
    other = [i for i in suite["instances"] if i["id"] in suite["splits"]["adapt"]][:2]
    items = [Item(f"c/{i['id']}", list(second)[0], i, 1) for i in other]  # other instances too
    out = run_batch(items, suite, env, ex, second, OracleReasoner(), cfg)
    assert all(o.decisions == 2 for o in out)
    assert segment.TRACES["count"] == traces, "a new harness revision recompiled the segment"
    for key in set(segment._PROGRAMS) - before:  # and no silent recompile for a new placement
        for fn in segment._PROGRAMS[key]:
            assert fn._cache_size() <= 1


@pytest.mark.slow
def test_mjx_and_c_backends_agree_on_a_rollout(tmp_path):
    suite, ex, _ = _setup()
    revs = {revision_digest(GOOD.read_text()): str(GOOD)}
    res = {}
    for backend in ("mujoco", "mjx"):
        env = EnvConfig(width=16, height=12, backend=backend)
        out = run_batch(_items(suite, list(revs), n=2), suite, env, ex, revs, OracleReasoner(0.0),
                        RolloutConfig(max_decisions=6))
        res[backend] = out
    for c, x in zip(res["mujoco"], res["mjx"]):
        assert c.decisions == x.decisions
        assert abs(c.metrics["path_length"] - x.metrics["path_length"]) < 0.05
        assert abs(c.metrics["navigation_error"] - x.metrics["navigation_error"]) < 0.05
    assert np.isfinite([o.metrics["path_length"] for o in res["mjx"]]).all()


def test_bench_engine_timing_clocks_the_real_loop():
    """bench.engine_timing wraps the engine's collaborators; it must still find them."""
    from bench import engine_timing
    r = engine_timing.measure("mujoco", "base", 2, max_decisions=2)
    assert r["boundaries"] == 2 and sum(r["outcomes"].values()) == 2 and r["steps_per_s"] > 0
    assert r["per_boundary"]["segment_s"] > 0 and r["per_boundary"]["harness_reasoner_s"] > 0


def test_bench_host_probe_reports_each_workload_median_and_fastest():
    """The host speed probe printed beside every timed command (bench.common.host_probe)."""
    from bench.common import host_probe
    p = host_probe(times=3)
    assert set(p) == {"python_s", "python_min_s", "numpy_s", "numpy_min_s"}
    assert 0 < p["python_min_s"] <= p["python_s"] and 0 < p["numpy_min_s"] <= p["numpy_s"]
