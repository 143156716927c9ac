"""The reasoner path's faults that no retry fixes stop the run with one line; a lost connection is
one console line per episode and recorded; one spend cap covers the reasoner and the agents."""

from __future__ import annotations

import json
import socket

import numpy as np
import pytest

from harness.api import ReasonerError, ReasonerFatal
from harness.llm import CallLog, ChatClient, LLMCallError, TokenBudget, share_budget, summarize_calls
from harness.reasoners.base import FrameView
from harness.reasoners.openai_compat import OpenAIReasoner, fatal_reasoner
from tests.fake_chat_server import http_error, reply, server  # noqa: F401 - the fixture

KEY = "sk-fatal-test-123"
GOOD = {"reached": False, "visible": True, "direction": "left", "evidence": "R_3: a door"}
PAYLOAD = {"goal": {"instruction": "go to the door", "completion": "at the door", "target": "door"}, "frames": [3]}
FRAMES = [FrameView(3, 1.5, np.zeros((8, 8, 3), np.uint8), np.ones((8, 8), np.float32),
                    np.full((8, 8), -1, np.int16), {"odometry": [0.0, 0.0, 0.0]})]


def _reasoner(url, tmp_path, **kw):
    return OpenAIReasoner(url, "fake-model", api_key=KEY, timeout_s=0.5, retries=2, image_size=8, backoff_s=0.01,
                          call_log=CallLog(tmp_path / "calls.jsonl"), **kw)


@pytest.mark.parametrize("action", [http_error(401), http_error(403), http_error(404),
                                    http_error(400, body=b'{"error": {"message": "model not found: fake-model"}}')])
def test_a_fault_no_retry_fixes_is_fatal_and_asked_once(server, tmp_path, action):
    server.set(action)
    r = _reasoner(server.url, tmp_path)
    for _ in range(3):
        with pytest.raises(ReasonerFatal, match="cannot answer"):
            r.answer("goal_status", PAYLOAD, FRAMES)
    assert len(server.requests) == 1  # latched: later decisions do not ask again
    assert fatal_reasoner(object(), r) is r.fatal


@pytest.mark.parametrize("action", [http_error(500), http_error(400), reply("{not json")])
def test_a_passing_fault_stays_an_ordinary_reasoner_error(server, tmp_path, action):
    server.set(action)
    r = _reasoner(server.url, tmp_path)
    with pytest.raises(ReasonerError) as err:
        r.answer("goal_status", PAYLOAD, FRAMES)
    assert not isinstance(err.value, ReasonerFatal) and r.fatal is None
    server.set(reply(GOOD))
    assert r.answer("goal_status", PAYLOAD, FRAMES)["direction"] == "left"


def _closed_port_url() -> str:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there: connection refused
    return f"http://127.0.0.1:{port}/v1"


def test_connection_loss_is_one_line_per_episode_and_recorded(server, tmp_path):
    lines = []
    server.set(reply(GOOD))
    c = ChatClient(_closed_port_url(), "m", timeout_s=0.5, retries=1, backoff_s=0.01,
                   log=CallLog(tmp_path / "calls.jsonl"), notify=lines.append)
    for _ in range(3):  # three calls while the server is gone: one line
        with pytest.raises(LLMCallError):
            c.complete("goal_status", [{"role": "user", "content": "x"}], lambda v: v)
    assert len(lines) == 1 and "lost the connection" in lines[0]
    c.base_url = server.url  # it is back
    c.complete("goal_status", [{"role": "user", "content": "x"}], lambda v: v)
    c.complete("goal_status", [{"role": "user", "content": "x"}], lambda v: v)
    assert len(lines) == 2 and "answers again, after 6 failed attempt(s)" in lines[1]
    c.base_url = _closed_port_url()  # a second episode: a second line
    with pytest.raises(LLMCallError):
        c.complete("goal_status", [{"role": "user", "content": "x"}], lambda v: v)
    assert len(lines) == 3
    events = [json.loads(x).get("event") for x in (tmp_path / "calls.jsonl").read_text().splitlines()]
    assert [e for e in events if e] == ["connection_lost", "connection_restored", "connection_lost"]
    s = summarize_calls(tmp_path / "calls.jsonl")
    assert s["connection"] == {"connection_lost": 2, "connection_restored": 1} and s["attempts"] == 10


def test_one_budget_covers_reasoner_and_agents(server, tmp_path):
    server.set(reply(GOOD, usage=(3000, 1000)))
    budget = TokenBudget(4600)
    agent = ChatClient(server.url, "m", max_tokens=512, log=CallLog(None))
    r = _reasoner(server.url, tmp_path, max_tokens=512)
    share_budget(budget, agent, r, object())
    agent.complete("analysis", [{"role": "user", "content": "x"}], lambda v: v)  # the agent spends 4000
    assert budget.spent == 4000
    with pytest.raises(ReasonerFatal, match="--max-tokens-total"):  # the reasoner's call (~850 tokens) would pass 4600
        r.answer("goal_status", PAYLOAD, FRAMES)
    assert len(server.requests) == 1  # refused before the call


def _fake_run(cli, tmp_path, url, extra=()):
    common = ["--world", "tests.fake_world:WORLD", "--suite", "fake-lh", "--reasoner", "openai", "--base-url", url,
              "--model", "fake-model", "--api-key-env", "FATAL_TEST_KEY", "--out", str(tmp_path / "run")]
    return cli(common + list(extra))


@pytest.mark.parametrize("which", ["adapt", "evaluate"])
def test_both_clis_authenticate_and_stop_at_a_401_with_one_line(server, tmp_path, monkeypatch, capsys, which):
    from adahvla_jax.cli import main as evaluate_main
    from adapt.cli import main as adapt_main
    monkeypatch.setenv("FATAL_TEST_KEY", KEY)
    server.set(http_error(401, body=b'{"error": {"message": "invalid api key"}}'))
    if which == "adapt":
        rc = _fake_run(adapt_main, tmp_path, server.url, ["--budget", "2", "--race", "6", "--test-repeats", "1"])
    else:
        rc = _fake_run(evaluate_main, tmp_path, server.url, ["--repeats", "1", "--limit", "4", "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert err[-1].startswith("error: the reasoner at") and "HTTP 401" in err[-1] and "Traceback" not in "".join(err)
    assert {r["headers"].get("Authorization") for r in server.requests} == {f"Bearer {KEY}"}
    assert 1 <= len(server.requests) <= 6  # at most the asks already in flight, never one per decision
