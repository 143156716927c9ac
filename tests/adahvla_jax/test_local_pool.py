"""A C-engine batch split over local processes gives the results of one process, bit for bit."""

import json
from dataclasses import replace

import pytest

from adahvla_jax.config import EnvConfig, EvalConfig, RolloutConfig
from adahvla_jax.evaluate import evaluate
from adahvla_jax.local_pool import MIN_SHARE, shares
from adahvla_jax.worlds import load_suite

FAKE = EvalConfig(env=EnvConfig(suite="fake-lh", backend="mujoco"), split="test",
                  rollout=RolloutConfig(repeats=2, max_decisions=20))


def test_a_split_batch_equals_one_process(tmp_path):
    one = evaluate(replace(FAKE, rollout=replace(FAKE.rollout, local_processes=1)), tmp_path / "one", show_progress=False)
    two = evaluate(replace(FAKE, rollout=replace(FAKE.rollout, local_processes=2)), tmp_path / "two", show_progress=False)
    assert one["local_processes"] == 1 and two["local_processes"] == 2
    assert one["per_instance"] == two["per_instance"] and one["success_rate"] == two["success_rate"]
    n = 2 * len(load_suite("fake-lh")["splits"]["test"])
    for run in ("one", "two"):  # every rollout's evidence, whichever process wrote it
        assert len(list((tmp_path / run / "evidence").glob("*.msgpack"))) == n
    a = sorted(p.name for p in (tmp_path / "one" / "evidence").iterdir())
    assert a == sorted(p.name for p in (tmp_path / "two" / "evidence").iterdir())
    assert json.loads((tmp_path / "two" / "results.json").read_text())["n_rollouts"] == n


def test_what_is_not_split():
    assert shares("mjx", 1000, 0, offline=True) == 1  # one device program
    assert shares("mujoco", 1000, 0, offline=False) == 1  # an LLM reasoner's client stays in one process
    assert shares("mujoco", 2 * MIN_SHARE - 1, 4, offline=True) == 1  # shares too small to pay
    assert shares("mujoco", 1000, 1, offline=True) == 1
    assert shares("mujoco", 1000, 3, offline=True) == 3


def test_a_dead_local_process_loses_nothing(tmp_path, monkeypatch, capfd):
    """A worker process that dies mid-batch (killed, out of memory): its share is rolled out in the
    calling process, and the results are still those of one process."""
    import adahvla_jax.local_pool as lp
    one = evaluate(replace(FAKE, rollout=replace(FAKE.rollout, local_processes=1)), None, show_progress=False)
    monkeypatch.setattr(lp, "_run_share", _die)
    lp.shutdown()  # a fresh pool, whose workers run the patched function
    try:
        two = evaluate(replace(FAKE, rollout=replace(FAKE.rollout, local_processes=2)), None, show_progress=False)
    finally:
        lp.shutdown()
    assert two["per_instance"] == one["per_instance"] and "died" in capfd.readouterr().err


def _die(blob):
    import os
    os._exit(9)


@pytest.mark.slow
def test_by_default_only_a_world_whose_rollouts_split_exactly_is_split(tmp_path):
    from adahvla_jax.worlds import get_world, register_world
    n = 2 * len(load_suite("fake-lh")["splits"]["test"])
    assert evaluate(FAKE, None, show_progress=False)["local_processes"] == shares("mujoco", n, 0, True)  # one per core
    register_world(replace(get_world("fake"), split_exact=False))
    try:
        assert evaluate(FAKE, None, show_progress=False)["local_processes"] == 1
        forced = replace(FAKE, rollout=replace(FAKE.rollout, local_processes=2))
        assert evaluate(forced, None, show_progress=False)["local_processes"] == 2
    finally:
        register_world(replace(get_world("fake"), split_exact=True))


def test_a_local_process_ignores_ctrl_c_and_leaves_with_the_process_that_started_it():
    """Ctrl-C is the run's to handle (a worker still importing would print a traceback), and a run
    killed mid-batch (SIGKILL: no clean-up of its own) leaves no worker rolling out its share."""
    import subprocess
    import sys
    import time
    from pathlib import Path
    script = ("import time, adahvla_jax.local_pool as lp\n"
              "pool, _ = lp._get_pool(1)\nlp._submit(pool, time.sleep, 600)\n"
              "print(*pool._processes, flush=True)\ntime.sleep(600)\n")
    run = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    worker = int(run.stdout.readline())
    status = Path(f"/proc/{worker}/status").read_text()
    blocked = int(next(line for line in status.splitlines() if line.startswith("SigBlk:")).split()[1], 16)
    assert blocked & (1 << (2 - 1)), "SIGINT is not blocked in the local process"  # SIGINT is signal 2
    time.sleep(1)
    run.kill()
    run.wait()
    def gone() -> bool:  # exited: no process, or a zombie nobody has reaped yet
        try:
            return Path(f"/proc/{worker}/stat").read_text().split(")")[-1].split()[0] == "Z"
        except FileNotFoundError:
            return True
    deadline = time.monotonic() + 20
    while not gone() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert gone(), "the local process outlived the run that started it"


def test_a_batch_run_as_parts_equals_one_batch(tmp_path):
    """RolloutConfig.max_batch: a batch over the limit runs as parts one after another, with the
    results and evidence of one batch and the time of all its parts."""
    whole = evaluate(replace(FAKE, rollout=replace(FAKE.rollout, local_processes=1)), tmp_path / "whole",
                     show_progress=False)
    parts = evaluate(replace(FAKE, rollout=replace(FAKE.rollout, local_processes=1, max_batch=3)), tmp_path / "parts",
                     show_progress=False)
    assert whole["n_rollouts"] > 3 and parts["per_instance"] == whole["per_instance"]
    a = sorted(p.name for p in (tmp_path / "whole" / "evidence").iterdir())
    assert a and a == sorted(p.name for p in (tmp_path / "parts" / "evidence").iterdir())
    assert parts["timing"]["segments"] > 0
