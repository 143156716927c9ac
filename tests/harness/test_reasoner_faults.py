"""The openai reasoner against a scripted fake server, every fault: no traceback, each attempt in
calls.jsonl and its summary, the spend cap held, the engine counting what the reasoner could not answer."""

from __future__ import annotations

import json
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from harness.api import ReasonerError
from harness.llm import CallLog, attach_call_log, summarize_calls
from harness.reasoners.base import FrameView
from harness.reasoners.openai_compat import PROMPTS_DIR, OpenAIReasoner
from tests.fake_chat_server import empty_choices, http_error, null_content, reply, server  # noqa: F401 - the fixture

KEY = "sk-test-SECRET-0987654321"
GOOD = {"reached": False, "visible": True, "direction": "left", "evidence": "R_3: the door is left"}
PAYLOAD = {"goal": {"instruction": "go to the door", "completion": "at the door", "target": "blue door"},
           "frames": [3]}


def _frames():
    rng = np.random.default_rng(0)
    return [FrameView(3, 1.5, rng.integers(0, 255, (24, 32, 3), dtype=np.uint8), np.ones((24, 32), np.float32),
                      np.full((24, 32), -1, np.int16), {"odometry": [0.0, 0.0, 0.0]})]


def _reasoner(server, tmp_path, **kw):
    kw = {"api_key": KEY, "timeout_s": 0.4, "retries": 2, "image_size": 32, "backoff_s": 0.01,
          "call_log": CallLog(tmp_path / "calls.jsonl"), **kw}
    return OpenAIReasoner(server.url, "fake-model", **kw)


CASES = {  # name: (script, answered, statuses of the attempts)
    "good": ([reply(GOOD)], True, ["ok"]),
    "fenced": ([reply(GOOD, fence=True)], True, ["ok"]),
    "no_usage": ([reply(GOOD, usage=None)], True, ["ok"]),
    "malformed_then_good": ([reply("{not json"), reply(GOOD)], True, ["malformed", "ok"]),
    "malformed": ([reply("{not json")], False, ["malformed"] * 3),
    "null_content": ([null_content()], False, ["null_content"] * 3),
    "wrong_types": ([reply({**GOOD, "reached": "yes"})], False, ["invalid"] * 3),
    "empty_choices": ([empty_choices()], False, ["empty_choices"] * 3),
    "http_401": ([http_error(401)], False, ["http_401"]),
    "http_404": ([http_error(404)], False, ["http_404"]),
    "http_429_retry_after": ([http_error(429, {"Retry-After": "0.3"}), reply(GOOD)], True, ["http_429", "ok"]),
    "http_500": ([http_error(500)], False, ["http_500"] * 3),
    "slow": ([reply(GOOD, delay=1.5)], False, ["timeout"] * 3),
}


@pytest.mark.parametrize("case", list(CASES))
def test_every_fault_is_answered_or_reasoner_error_and_recorded(server, tmp_path, case):
    script, answered, statuses = CASES[case]
    server.set(*script)
    r = _reasoner(server, tmp_path)
    t0 = time.monotonic()
    if answered:
        assert r.answer("goal_status", PAYLOAD, _frames(), "inst/r0") == GOOD
    else:
        with pytest.raises(ReasonerError) as info:  # the only thing that may come out
            r.answer("goal_status", PAYLOAD, _frames(), "inst/r0")
    wall = time.monotonic() - t0
    lines = [json.loads(x) for x in (tmp_path / "calls.jsonl").read_text().splitlines()]
    if not answered:  # the harness is told why, as the log says
        assert f"goal_status failed after {len(statuses)} attempt(s)" in str(info.value)
        assert lines[-1]["error"][:40] in str(info.value)
    assert [x["status"] for x in lines] == statuses
    assert [x["attempt"] for x in lines] == list(range(1, len(statuses) + 1))
    assert all(x["role"] == "goal_status" and x["model"] == "fake-model" and x["key"] == "inst/r0" for x in lines)
    assert all(x["error"] for x in lines if x["status"] != "ok") and all(not x["error"] for x in lines if x["status"] == "ok")
    assert len(server.requests) == len(statuses)  # a refused status (401/404) is not retried
    assert all(req["body"]["max_tokens"] == 512 for req in server.requests)
    s = summarize_calls(tmp_path / "calls.jsonl")
    assert s == r.call_log.summary()
    assert s["calls"] == 1 and s["attempts"] == len(statuses) and s["failed_calls"] == int(not answered)
    assert sum(s["failures"].values()) == sum(x != "ok" for x in statuses)
    assert r.usage["requests"] == len(statuses) and r.usage["failures"] == sum(x != "ok" for x in statuses)
    if case == "no_usage":
        (line,) = lines
        assert line["tokens_estimated"] and line["prompt_tokens"] > 300  # the prompt text + one image
        assert s["estimated_tokens"] == s["total_tokens"] > 0
    if case == "good":
        assert lines[0]["prompt_tokens"] == 100 and not lines[0]["tokens_estimated"]
    if case == "malformed_then_good":  # the retry tells the model what was wrong with its reply
        retry = server.requests[1]["body"]["messages"]
        assert retry[-2] == {"role": "assistant", "content": "{not json"} and "rejected" in retry[-1]["content"]
    if case == "wrong_types":
        assert "reached" in lines[0]["error"]
    if case == "http_429_retry_after":
        assert server.requests[1]["t"] - server.requests[0]["t"] >= 0.3
        assert lines[1]["wait_s"] == pytest.approx(0.3) and s["seconds_waiting"] >= 0.3
    if case == "slow":
        assert wall < 3.0  # three 0.4 s timeouts and two short backoffs, not three 1.5 s stalls
        assert all(x["tokens_estimated"] and x["completion_tokens"] == 512 for x in lines)  # the worst case
    text = (tmp_path / "calls.jsonl").read_text()
    assert KEY not in text and "Authorization" not in text and "Bearer" not in text


def test_retry_after_is_capped(server, tmp_path):
    server.set(http_error(503, {"Retry-After": "3600"}), reply(GOOD))
    r = _reasoner(server, tmp_path, retry_after_cap_s=0.2)
    t0 = time.monotonic()
    assert r.answer("goal_status", PAYLOAD, [], "k")["direction"] == "left"
    assert time.monotonic() - t0 < 2.0
    assert [json.loads(x)["wait_s"] for x in (tmp_path / "calls.jsonl").read_text().splitlines()] == [0.0, 0.2]


def test_a_header_echoing_error_page_never_leaks_the_key(server, tmp_path):
    server.set(http_error(500, body=json.dumps({"echo": f"Authorization: Bearer {KEY}"}).encode()))
    r = _reasoner(server, tmp_path, retries=0)
    with pytest.raises(ReasonerError) as info:
        r.answer("plan", {"instruction": "x"}, [], "k")
    assert KEY not in str(info.value) and KEY not in (tmp_path / "calls.jsonl").read_text()


@pytest.mark.parametrize("usage", [(300, 512), None])
def test_spend_cap_is_checked_before_the_call(server, tmp_path, usage):
    server.set(reply(GOOD, usage=usage))
    cap, max_tokens = 6000, 512
    r = _reasoner(server, tmp_path, max_tokens=max_tokens, max_tokens_total=cap)
    answered, refused = 0, None
    for _ in range(20):
        try:
            r.answer("goal_status", PAYLOAD, _frames(), "k")
            answered += 1
        except ReasonerError as e:
            refused = str(e)
            break
    assert refused is not None and "spend cap" in refused and answered >= 1
    spent = r.usage["prompt_tokens"] + r.usage["completion_tokens"]
    assert spent <= cap  # billed no more than estimated here: the cap holds exactly (the bound: + max_tokens)
    lines = [json.loads(x) for x in (tmp_path / "calls.jsonl").read_text().splitlines()]
    assert lines[-1]["status"] == "refused_by_cap" and len(server.requests) == answered  # refused: never sent
    assert summarize_calls(tmp_path / "calls.jsonl")["failures"] == {"refused_by_cap": 1}


def test_spend_cap_holds_under_concurrent_answers(server, tmp_path):
    server.set(reply(GOOD, usage=(400, 512), delay=0.05))
    cap, max_tokens = 5000, 512
    r = _reasoner(server, tmp_path, max_tokens=max_tokens, max_tokens_total=cap, retries=0)

    def ask(_):
        try:
            return r.answer("goal_status", PAYLOAD, _frames(), "k")
        except ReasonerError as e:
            return str(e)
    with ThreadPoolExecutor(8) as pool:
        out = list(pool.map(ask, range(16)))
    assert any(isinstance(o, dict) for o in out) and any(isinstance(o, str) and "spend cap" in o for o in out)
    assert r.usage["prompt_tokens"] + r.usage["completion_tokens"] <= cap  # calls in flight reserve theirs


def test_world_prompts(server, tmp_path):
    nav = _reasoner(server, tmp_path)
    arm = _reasoner(server, tmp_path, world="tabletop")
    for reasoner, word in ((nav, "quadruped"), (arm, "Panda")):
        server.set(reply({"goals": [{"instruction": "open the drawer", "completion": "the drawer is open",
                                     "target": "drawer"}]}))
        reasoner.answer("plan", {"instruction": "open the drawer"}, [], "k")
        system = server.requests[0]["body"]["messages"][0]["content"]
        assert word in system
    assert "quadruped" not in arm._prompts["plan"] + arm._prompts["goal_status"] + arm._prompts["task_status"]
    assert sorted(p.name for p in (PROMPTS_DIR / "tabletop").glob("*.md")) == \
        ["goal_status.md", "plan.md", "task_status.md"]
    with pytest.raises(ValueError, match="navigation, tabletop"):
        _reasoner(server, tmp_path, world="moon")


def test_make_reasoner_picks_the_worlds_prompts_and_options():
    from adahvla_jax.config import EnvConfig, EvalConfig, HarnessConfig
    from adahvla_jax.evaluate import make_reasoner
    h = HarnessConfig(reasoner="openai", base_url="http://127.0.0.1:1/v1", model="m", reasoner_timeout=7.0,
                      reasoner_retries=5)
    arm = make_reasoner(EvalConfig(env=EnvConfig(suite="arena-lh-l1"), harness=h))
    nav = make_reasoner(EvalConfig(env=EnvConfig(suite="navila-lh"), harness=h))
    assert arm.world == "tabletop" and nav.world == "navigation"
    assert arm.client.timeout_s == 7.0 and arm.client.retries == 5


def test_evaluate_cli_has_reasoner_options():
    from adahvla_jax.cli import build_parser
    args = build_parser().parse_args(["--reasoner-timeout", "5", "--reasoner-retries", "0"])
    assert args.reasoner_timeout == 5.0 and args.reasoner_retries == 0


def test_a_batch_log_is_written_to_every_folder_and_counted_once(server, tmp_path):
    server.set(reply(GOOD))
    r = _reasoner(server, tmp_path, call_log=None)
    log = attach_call_log(r, [tmp_path / "a", None, tmp_path / "b"])
    r.answer("goal_status", PAYLOAD, [], "k")
    a, b = (tmp_path / "a" / "calls.jsonl").read_text(), (tmp_path / "b" / "calls.jsonl").read_text()
    assert a == b and len(a.splitlines()) == 1
    assert summarize_calls([tmp_path / "a" / "calls.jsonl", tmp_path / "b" / "calls.jsonl"])["calls"] == 1
    assert log.summary()["calls"] == 1
    assert attach_call_log(object(), [tmp_path]) is None  # no LLM behind it: no file


def test_engine_counts_unavailable_asks_in_the_outcome_and_summary(server):
    from adahvla_jax.engine import Outcome
    from adahvla_jax.reasoner_service import Reasoners
    from adahvla_jax.summary import summarize
    from adahvla_jax.worlds import get_world
    server.set(http_error(400))  # refused, not fatal (a 401 stops the run: ReasonerFatal)
    backend = OpenAIReasoner(server.url, "fake-model", timeout_s=0.4, retries=0)
    frames = [{3: _frames()[0]}, {3: _frames()[0]}]
    serve = Reasoners(backend, frames, [None, None], ["a/r0", "b/r0"], {"A": 0, "B": 1})
    for key in ("A", "A", "B"):
        with pytest.raises(ReasonerError, match="HTTP 400"):
            serve(key, "goal_status", PAYLOAD)
    nav = {"spl": 0.0, "navigation_error": 1.0, "oracle_success": False, "path_length": 2.0}
    failed = Outcome("A", "d", "a", 0, status="timeout", reason="time limit of 180 sim-seconds reached",
                     metrics={**nav, "success": False})
    lucky = Outcome("B", "d", "b", 0, status="completed", metrics={**nav, "success": True})
    serve.note_unavailable(0, failed)
    serve.note_unavailable(1, lucky)
    assert failed.reasoner_unavailable == 2 and "reasoner unavailable at 2 ask(s)" in failed.reason
    assert "HTTP 400" in failed.reason and failed.reason.startswith("time limit")
    assert lucky.reasoner_unavailable == 1 and lucky.reason == ""
    s = summarize([failed, lucky], 1, get_world("navigation").metric_keys())
    assert s["reasoner_unavailable"] == 3 and s["failure_reasons"] == {"reasoner unavailable": 1}
    assert s["per_instance"][0]["reasoner_unavailable"] == 2

