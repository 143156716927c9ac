"""The console of the main job: Ctrl-C stops within seconds with one line naming --resume (no
traceback), also one that Python dropped in a gc callback; --resume says where it goes on; a folder of another run is refused in one line; the
progress bar counts rollouts that ended, out of the batch."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

FAKE = ["--world", "tests.fake_world:WORLD", "--suite", "fake-lh"]


def _env():
    return {**os.environ, "PYTHONUNBUFFERED": "1"}


def test_ctrl_c_is_one_line_naming_resume_and_resume_says_where(tmp_path):
    out = tmp_path / "run"
    p = subprocess.Popen([sys.executable, "-m", "adahvla_jax.adapt", *FAKE, "--budget", "12", "--race", "6",
                          "--test-repeats", "1", "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env=_env(), start_new_session=True)
    t_end = time.monotonic() + 90
    for line in p.stdout:  # interrupt once the loop is scoring
        if "scoring" in line or time.monotonic() > t_end:
            break
    t0 = time.monotonic()
    os.killpg(p.pid, signal.SIGINT)  # a terminal's Ctrl-C reaches the whole foreground group
    _, err = p.communicate(timeout=30)
    took = time.monotonic() - t0
    assert p.returncode == 130 and took < 8, (p.returncode, took)
    lines = [x for x in err.strip().splitlines() if x.strip()]
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    assert lines[-1] == f"interrupted; what was scored is kept: continue with `python -m adahvla_jax.adapt --resume {out}`"
    saved = json.loads((out / "config.json").read_text())["args"]
    assert saved["budget"] == 12
    r = subprocess.run([sys.executable, "-m", "adahvla_jax.adapt", *FAKE, "--budget", "3", "--race", "6",
                        "--test-repeats", "1", "--out", str(out)],
                       capture_output=True, text=True, env=_env(), timeout=60)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        f"error: {out} already holds a run with other arguments (budget); continue it with "
        f"`python -m adahvla_jax.adapt --resume {out}`, or choose another --out"]


DROPPED = """
import gc, os, signal
from adahvla_jax import interrupt
{install}
def callback(phase, info):  # a Ctrl-C handled inside a gc callback (JAX has one) is printed and dropped
    if phase == "start":
        gc.callbacks.remove(callback)
        os.kill(os.getpid(), signal.SIGINT)
        sum(range(10))
gc.callbacks.append(callback)
gc.collect()
try:
    interrupt.check()
    print("went on")
except KeyboardInterrupt:
    print("stopped")
"""


def test_a_ctrl_c_that_a_gc_callback_dropped_stops_the_run_at_the_next_check():
    def run(install):
        return subprocess.run([sys.executable, "-c", DROPPED.format(install=install)], capture_output=True,
                              text=True, timeout=60)
    caught, bare = run("interrupt.catch()"), run("")
    assert caught.stdout.strip() == "stopped" and caught.stderr == "", caught  # and the dropped one is not printed
    assert bare.stdout.strip() == "went on" and "KeyboardInterrupt" in bare.stderr, bare  # Python alone drops it


def test_resume_says_where_it_goes_on(tmp_path):
    from adapt.run_folder import where_it_resumes
    r = tmp_path / "restart_0"
    r.mkdir()
    (r / "graph.json").write_text(json.dumps({"nodes": [{"adapt": {"success_rate": 1}}, {"adapt": None}],
                                              "done": False}))
    (tmp_path / "restart_1").mkdir()
    (tmp_path / "restart_1" / "graph.json").write_text(json.dumps({"nodes": [], "done": True}))
    assert where_it_resumes(tmp_path) == (f"resuming {tmp_path}: restart_0: 2 candidate(s), 1 scored; "
                                          "restart_1: done; no test yet")


def test_the_bar_counts_rollouts_done_out_of_the_batch(tmp_path, capsys):
    from adahvla_jax.cli import main
    assert main([*FAKE, "--repeats", "2", "--limit", "3", "--split", "test", "--out", str(tmp_path / "e")]) == 0
    err = capsys.readouterr().err
    assert "6/6" in err and "rollout" in err and "/20" not in err  # not boundaries against the decision cap
