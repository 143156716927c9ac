"""Sharding the instance axis over 4 (forced host) devices gives the single-device results,
instance by instance. Each run is a fresh process: the device count is fixed when JAX starts."""

import pytest
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = r"""
import json, sys
import jax
from adahvla_jax.worlds import get_world, load_suite
from adahvla_jax import registry
from adahvla_jax.config import EnvConfig, RolloutConfig
from adahvla_jax.engine import Item, run_batch
from executors.navila_procedural import NavilaConfig, NavilaProcedural
from harness.reasoners.oracle import OracleReasoner
from harness.sandbox import revision_digest
suite = load_suite("navila-lh")
path = get_world("navigation").harnesses["initial"]
d = revision_digest(path.read_text())
insts = [i for i in suite["instances"] if i["id"] in suite["splits"]["test"]][:4]
items = [Item(f"{i['id']}", d, i, 0) for i in insts]
out = run_batch(items, suite, EnvConfig(width=16, height=12, backend="mjx"), NavilaProcedural(NavilaConfig(width=16, height=12)),
                {d: str(path)}, OracleReasoner(), RolloutConfig(max_decisions=4))
from adahvla_jax.worlds import programs as segment
prog = next(iter(segment._PROGRAMS.values()))[0]
print(json.dumps({"devices": len(jax.local_devices()), "compiled_for": prog._cache_size(), "out": [[o.key, o.status, o.decisions, o.metrics] for o in out]}))
"""


def _run(devices: int) -> dict:
    flags = os.environ.get("XLA_FLAGS", "")  # the suite's (tests/conftest.py), plus the device count
    if "--xla_cpu_use_fusion_emitters" not in flags:
        flags += " --xla_cpu_use_fusion_emitters=false"
    env = dict(os.environ, PYTHONPATH=str(ROOT), XLA_FLAGS=f"{flags} --xla_force_host_platform_device_count={devices}")
    p = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_four_devices_equal_one():
    one, four = _run(1), _run(4)
    assert one["devices"] == 1 and four["devices"] == 4
    assert four["compiled_for"] == 1  # one program, its inputs split over the 4 devices
    for a, b in zip(one["out"], four["out"]):
        assert a[:3] == b[:3]
        for k in a[3]:
            assert abs(a[3][k] - b[3][k]) < 1e-4, (a[0], k, a[3][k], b[3][k])


@pytest.mark.slow
def test_two_processes_split_the_items_and_merge(tmp_path):
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    args = [sys.executable, "-m", "adahvla_jax.evaluate", "--split", "adapt", "--limit", "2", "--repeats", "2",
            "--max-decisions", "3", "--camera", "16x12", "--out", str(tmp_path), "--no-progress",
            "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2", "--process-id"]
    procs = [subprocess.Popen(args + [str(k)], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
             for k in (0, 1)]
    for p in procs:
        p.wait(timeout=300)
        assert p.returncode == 0, p.stderr.read()[-2000:]
    parts = [json.loads((tmp_path / f"results.p{k}.json").read_text()) for k in (0, 1)]
    assert [p["n_rollouts"] for p in parts] == [2, 2]
    merged = json.loads((tmp_path / "results.json").read_text())
    assert merged["n_rollouts"] == 4 and merged["processes"] == 2
    keys = {o["key"] for p in parts for o in p["per_instance"]}
    assert keys == {o["key"] for o in merged["per_instance"]} and len(keys) == 4
