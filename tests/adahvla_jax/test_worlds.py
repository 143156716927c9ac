"""Worlds are specs in one registry: a new one is one registration, and it runs through evaluate
and adapt end to end; nothing outside a world's own modules tests a suite name."""

import json
import re
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from adahvla_jax.config import EnvConfig, EvalConfig, HarnessConfig, RolloutConfig
from adahvla_jax.evaluate import build_run, evaluate
from adahvla_jax.worlds import get_world, load_suite, register_world, unregister_world, world_of

ROOT = Path(__file__).resolve().parents[2]
FAKE = EvalConfig(env=EnvConfig(suite="fake-lh"), split="test", rollout=RolloutConfig(repeats=2, max_decisions=20))


def test_the_fake_world_runs_through_evaluate(tmp_path):
    res = evaluate(FAKE, tmp_path / "run", show_progress=False)
    assert res["world"] == "fake" and res["n_rollouts"] == 2 * len(load_suite("fake-lh")["splits"]["test"])
    assert res["metrics"] == ["success", "goal_fraction"] and res["n_failed"] == 0
    assert 0.5 < res["success_rate"] <= 1.0  # the initial harness plans the goals and confirms them
    lo, hi = res["success_rate_ci"]  # every SR has its interval: instances resampled
    assert 0.0 <= lo <= res["success_rate"] <= hi <= 1.0 and (lo < hi or res["success_rate"] in (0.0, 1.0))
    single = evaluate(replace(FAKE, harness=HarnessConfig(harness="single-vla")), None, show_progress=False)
    assert single["success_rate"] < res["success_rate"]  # the whole instruction: the nearer marker first
    saved = json.loads((tmp_path / "run" / "results.json").read_text())
    assert saved["config"]["env"]["suite"] == "fake-lh" and len(list((tmp_path / "run" / "evidence").iterdir())) == res["n_rollouts"]


def test_the_fake_world_keeps_its_oracle_default_and_has_a_perceiving_reasoner():
    run = build_run(FAKE)
    assert run.config.harness.reasoner == "oracle" and run.reasoner.privileged  # its default, resolved
    cfg = replace(FAKE, harness=HarnessConfig(reasoner="perceiving"))
    res = evaluate(cfg, None, show_progress=False)
    assert res["config"]["harness"]["reasoner"] == "perceiving" and res["n_failed"] == 0
    assert 0.3 < res["success_rate"] <= 1.0


def test_a_world_is_one_registration():
    spec = replace(get_world("fake"), name="fake-2", suites={"fake-2-lh": "tests.fake_world:load"})
    register_world(spec)
    try:
        assert world_of("fake-2-lh") is spec and get_world("fake-2") is spec
        run = build_run(EvalConfig(env=EnvConfig(suite="fake-2-lh"), split="adapt"))
        assert run.executor.name == "fake-vla" and run.config.env.width == 4  # the world's camera default
    finally:
        unregister_world("fake-2")
    with pytest.raises(ValueError, match="unknown suite 'fake-2-lh'; known: .*navila-lh"):
        world_of("fake-2-lh")


@pytest.mark.slow
def test_adapt_runs_on_a_registered_world_end_to_end(tmp_path):
    out = tmp_path / "adapt"
    cmd = [sys.executable, "-m", "adahvla_jax.adapt", "--world", "tests.fake_world:WORLD", "--suite", "fake-lh",
           "--out", str(out), "--budget", "3", "--repeats", "2", "--test-repeats", "1"]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    top = json.loads((out / "selected.json").read_text())
    assert top["suite"] == "fake-lh"
    graph = json.loads((out / "restart_0" / "graph.json").read_text())
    assert graph["done"] and len(graph["nodes"]) >= 2 and (out / "report.html").exists()
    assert "test split:" in p.stderr and "adapt pool, stage 1:" in p.stderr  # every phase shows progress, the test-split scoring too
    # the reference rows: Single VLA, Initial, Adapted and the oracle ceiling, each with its interval
    ref = top["reference"]
    assert set(ref["success_rate"]) == {"Single VLA", "Initial", "Adapted", "oracle ceiling"}
    for r in ref["success_rate"].values():
        assert r["low"] <= r["success_rate"] <= r["high"] and r["n"] == len(load_suite("fake-lh")["splits"]["test"])
    assert "Initial - Adapted" not in ref["differences"] and "Adapted - Initial" in ref["differences"]
    sr = {k: r["success_rate"] for k, r in ref["success_rate"].items()}
    assert sr["Adapted"] == top["success_rate"]  # one restart: the selected harness is the Adapted row
    assert sr["Single VLA"] < sr["Initial"] <= sr["oracle ceiling"]  # the plan helps; the ceiling bounds it
    assert "held-out test" in p.stdout and "Adapted - Initial" in p.stdout  # the console's closing table
    html = (out / "report.html").read_text()
    assert "against the baselines and the ceiling" in html and "oracle ceiling" in html
    assert "<h2>Frames of " in html and "data:image/jpeg;base64," in html  # the selected harness's evidence frames


SUITE_TEST = re.compile(r"""(startswith|==|!=|\bin\b)\s*\(?["'](navila|arena)-lh""")


def test_no_suite_name_tests_outside_the_world_specs():
    """A world is chosen by its spec, never by testing the suite's name in shared code."""
    offenders = []
    for pkg in ("adahvla_jax", "adapt", "harness", "executors", "bench"):
        for f in (ROOT / pkg).rglob("*.py"):
            if "worlds" in f.parts:
                continue
            for n, line in enumerate(f.read_text().splitlines(), 1):
                if SUITE_TEST.search(line) or "is_arm_suite" in line:
                    offenders.append(f"{f.relative_to(ROOT)}:{n}: {line.strip()}")
    assert not offenders, "\n".join(offenders)
