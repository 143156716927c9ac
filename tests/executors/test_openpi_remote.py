"""openpi's websocket policy-server protocol, both ends: openpi-client's own WebsocketClientPolicy
(unmodified) drives a head served by ``executors.serve``; ``--executor openpi-remote`` scores a
harness against a served head with the numbers of the local run; against a server of this test's
own, a reply that is an error or too late fails only its instance with the reason, and a server
that goes away fails the instances still running, the run going on. Servers bind 127.0.0.1 only
and are shut down by each test."""

import threading
import time

import numpy as np
import pytest

pytest.importorskip("websockets")
pytest.importorskip("openpi_client")
# openpi-client 0.1.2 calls websockets' connect() the pre-16 way (it still works): its warning, not ours
pytestmark = pytest.mark.filterwarnings("ignore:connect\\(\\) must be used as a context manager:DeprecationWarning")

from openpi_client import msgpack_numpy  # noqa: E402
from openpi_client.websocket_client_policy import WebsocketClientPolicy  # noqa: E402
from websockets.sync.server import serve as ws_serve  # noqa: E402

from adahvla_jax import cli  # noqa: E402
from adahvla_jax.config import EnvConfig, EvalConfig, ExecutorConfig, RolloutConfig  # noqa: E402
from adahvla_jax.evaluate import build_run  # noqa: E402
from executors import serve  # noqa: E402
from executors.openpi_remote import parse_address  # noqa: E402
from executors.vla.pixels import navila  # noqa: E402


@pytest.fixture(scope="module")
def served():
    server = serve.start(navila(), "127.0.0.1", 0)
    yield server
    server.shutdown()


@pytest.fixture
def served_cli():
    """``python -m executors.serve`` in its own process, on a free port of 127.0.0.1, for 120 s at most."""
    import subprocess
    import sys
    proc = subprocess.Popen([sys.executable, "-m", "executors.serve", "--policy", "navila-tiny-pixels", "--port", "0",
                             "--max-seconds", "120"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()  # "serving NAME on ws://127.0.0.1:PORT"
        assert line.startswith("serving "), (line, proc.stderr.read() if proc.poll() is not None else "")
        yield int(line.rsplit(":", 1)[1])
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_openpi_clients_own_websocket_policy_drives_a_served_head(served_cli):
    client = WebsocketClientPolicy("127.0.0.1", served_cli)  # openpi-client, as its users call it
    meta = client.get_server_metadata()
    assert meta["name"].startswith("navila-tiny-pixels")
    assert meta["keys"] == ["observation/image", "observation/state", "prompt"]
    w, h = meta["image_size"]
    rng = np.random.default_rng(0)
    obs = {"observation/image": rng.integers(0, 255, (h, w, 3), dtype=np.uint8),
           "observation/state": np.array([0.3, 0.0, 0.1], np.float32), "prompt": "walk to the red sofa"}
    out = client.infer(obs)
    assert out["actions"].shape[1] == 10 and out["actions"].dtype == np.float32 and "server_timing" in out
    np.testing.assert_array_equal(out["actions"], serve.PerExample(navila()).infer(obs)["actions"])
    other = client.infer({**obs, "prompt": "turn left and stop at the door"})["actions"]
    assert not np.array_equal(other, out["actions"])  # the prompt reached the policy as text
    with pytest.raises(RuntimeError, match="Error in inference server"):  # openpi's error path: a text frame
        client.infer({**obs, "prompt": 7})


def _evaluate(tmp_path, name, *args):
    out = tmp_path / name
    rc = cli.main(["--suite", "navila-lh", "--split", "dev", "--limit", "2", "--repeats", "1", "--max-decisions", "3",
                   "--no-progress", "--out", str(out), *args])
    import json
    res = json.loads((out / "results.json").read_text())
    return rc, res


def test_the_remote_executor_scores_a_harness_with_the_local_runs_numbers(served, tmp_path):
    rc_l, local = _evaluate(tmp_path, "local", "--executor", "navila-tiny-pixels")
    rc_r, remote = _evaluate(tmp_path, "remote", "--executor", "openpi-remote",
                             "--checkpoint", f"ws://127.0.0.1:{served.port}")
    assert rc_l == rc_r == 0
    assert remote["executor"]["server"] == f"ws://127.0.0.1:{served.port}"
    keep = ("status", "decisions", "metrics")
    assert [{k: o[k] for k in keep} for o in remote["per_instance"]] == \
        [{k: o[k] for k in keep} for o in local["per_instance"]]
    assert remote["success_rate"] == local["success_rate"] and remote["n_failed"] == 0
    assert any(o["metrics"]["path_length"] > 0.05 for o in remote["per_instance"])  # the served head drove


class OwnServer:
    """A policy server of this test's own, in openpi's protocol: fixed score chunks; an error for
    prompts holding ``bad``, a reply later than the client waits for prompts holding ``slow``;
    after ``last`` replies it shuts itself down."""

    def __init__(self, bad=None, slow=None, last=None):
        self.bad, self.slow, self.last, self.replies = bad, slow, last, 0
        self.server = ws_serve(self.handle, "127.0.0.1", 0, compression=None, max_size=None)
        self.port = self.server.socket.getsockname()[1]
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def handle(self, ws):
        ws.send(msgpack_numpy.packb({"image_size": [16, 16], "replan_every": 2}))
        for msg in ws:
            obs = msgpack_numpy.unpackb(msg)
            if self.bad and self.bad in obs["prompt"]:
                ws.send("Traceback (most recent call last):\nValueError: this server cannot read that")
                ws.close()
                return
            if self.slow and self.slow in obs["prompt"]:
                time.sleep(2.0)
            chunk = np.zeros((4, 10), np.float32)
            chunk[:, 3] = 1.0  # forward 75 cm
            ws.send(msgpack_numpy.packb({"actions": chunk}))
            self.replies += 1
            if self.last is not None and self.replies >= self.last:
                threading.Thread(target=self.server.shutdown, daemon=True).start()
                ws.close()
                return

    def close(self):
        self.server.shutdown()


def _remote_run(port, opts="", harness="single-vla"):
    cfg = EvalConfig(env=EnvConfig(suite="navila-lh", width=16, height=12),
                     executor=ExecutorConfig(name="openpi-remote", checkpoint=f"ws://127.0.0.1:{port}{opts}"),
                     rollout=RolloutConfig(repeats=1, max_decisions=3), split="dev", limit=2)
    run = build_run(cfg)
    words = [set(i["instruction"].split()) for i in run.suite["instances"] if i["id"] in run.instance_ids()]
    return run, sorted(words[0] - words[1])[0]


def _score(run, harness="single-vla"):
    return run.score({"h": run.harness(harness)}, {"h": None}, show_progress=False)["h"]["per_instance"]


@pytest.mark.parametrize("fault", ["error", "timeout"])
def test_a_server_error_or_a_late_reply_fails_only_that_instance(fault):
    probe = OwnServer()
    run, word = _remote_run(probe.port)  # which word only the first instance's instruction has
    probe.close()
    own = OwnServer(**({"bad": word} if fault == "error" else {"slow": word}))
    try:
        run, _ = _remote_run(own.port, "?timeout=0.5")
        t0 = time.monotonic()
        out = _score(run)
        assert time.monotonic() - t0 < 60
    finally:
        own.close()
    reason = out[0]["reason"]
    assert out[0]["status"] == "failed" and f"openpi policy server at ws://127.0.0.1:{own.port}" in reason
    assert ("failed: ValueError: this server cannot read that" if fault == "error" else "no reply within 0.5 s") \
        in reason, reason
    assert "R_0" in reason and "physics" not in reason
    assert out[1]["status"] == "timeout" and out[1]["decisions"] == 3, out[1]["reason"]


def test_a_server_that_goes_away_fails_the_running_instances_and_the_run_ends():
    own = OwnServer(last=3)
    try:
        run, _ = _remote_run(own.port, "?timeout=2&connect_timeout=2")
        out = _score(run)
    finally:
        own.close()
    assert all(o["status"] == "failed" for o in out), [o["reason"] for o in out]
    assert all(f"ws://127.0.0.1:{own.port}" in o["reason"] and ("gone" in o["reason"] or "no openpi" in o["reason"])
               for o in out), [o["reason"] for o in out]


def test_no_server_or_a_bad_address_is_one_line_at_start(capsys):
    import socket
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # a port nobody listens on
    rc = cli.main(["--suite", "navila-lh", "--split", "dev", "--limit", "1", "--no-progress", "--executor",
                   "openpi-remote", "--checkpoint", f"ws://127.0.0.1:{port}?connect_timeout=2"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and f"no openpi policy server at ws://127.0.0.1:{port}" in err, err
    with pytest.raises(ValueError, match="unknown option 'retries'"):
        parse_address("ws://127.0.0.1:1?retries=3")
    with pytest.raises(ValueError, match="not a policy server address"):
        parse_address("http://127.0.0.1")
