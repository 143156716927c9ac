"""The LLM adaptation agents against a scripted fake server, every fault and every role: no
traceback, the role abstains with the reason, each attempt in calls.jsonl and the summaries, the
spend cap checked before each call. The agents are driven directly on a one-rollout evidence folder."""

from __future__ import annotations

import json
import time

import msgpack
import pytest

from adapt.catalogue import BY_NAME
from adapt.llm_agents import LLMAgents
from adapt.loop import AdaptConfig
from harness.llm import summarize_calls
from tests.fake_chat_server import empty_choices, http_error, null_content, reply, server  # noqa: F401 - the fixture

KEY = "sk-test-agents-SECRET-42"
FIX = BY_NAME["progress-confirm-twice"]
HYP = {"events": [{"rollout": "i0/r0", "R": 2, "event": "advanced to goal 1"}], "signature": "lost_after_advance",
       "hypotheses": [{"name": "confirm-twice", "signature": "lost_after_advance", "mechanism": "progress",
                       "hypothesis": "one reached verdict advances too early",
                       "evidence": [{"rollout": "i0/r0", "request_ids": [2, 3]}],
                       "expected_effect": "fewer early advances", "indicator": "tag logged at the advance",
                       "falsifier": "no fewer early advances"}]}
REV = {"abstain": False, "hypothesis_index": 0, "tag": FIX.tag, "predicted_effect": "fewer early advances",
       "edits": [{"old": o, "new": n} for o, n in FIX.edits]}
ASSESS = {"targeted_effect": "improved", "overall": "better", "final": "up", "reasoning": "gated rollouts improved"}
GOOD = {"analysis": HYP, "revision": REV, "assessment": ASSESS}
WRONG = {"analysis": {"hypotheses": [{**HYP["hypotheses"][0], "evidence": 7}]},
         "revision": {**REV, "hypothesis_index": "0"},
         "assessment": {"targeted_effect": 3}}
CMP = {"n": 2, "n_triggered": 1, "n_gated": 1, "targeted_effect": 0, "targeted_goal_effect": 0,
       "overall_effect": 0, "regressions": 0, "newly_exposed_failure": False, "rows": []}


@pytest.fixture
def evidence(tmp_path):
    """One failed rollout: an advance, then recoveries (the events analysis reads)."""
    d = tmp_path / "evidence"
    d.mkdir()
    recs = [{"R": r, "handoff": {"progress": "advance" if r == 2 else "hold", "goal_index": int(r >= 2),
                                 "mechanisms": ["recover"] if r > 2 else [], "query": "go", "stop": False}}
            for r in range(7)]
    doc = {"key": "i0/r0", "records": recs,
           "outcome": {"status": "timeout", "metrics": {"success": False, "navigation_error": 2.5}}}
    (d / "i0_r0.msgpack").write_bytes(msgpack.packb(doc))
    return d


@pytest.fixture
def source():
    from adahvla_jax.worlds import get_world
    return get_world("navigation").harnesses["initial"].read_text()


def _agents(server, tmp_path, **kw):
    kw = {"timeout_s": 0.4, "retries": 2, "backoff_s": 0.01, "max_tokens": 256, **kw}
    return LLMAgents(AdaptConfig(), None, server.url, "fake-model", KEY, calls_path=tmp_path / "calls.jsonl", **kw)


def _lines(tmp_path):
    return [json.loads(x) for x in (tmp_path / "calls.jsonl").read_text().splitlines()]


def _run_role(role, agents, evidence, source):
    """One call of ``role``; returns (answered, what the loop gets)."""
    if role == "analysis":
        a = agents.analyse(evidence, set(), None)
        return bool(a["hypotheses"]), a
    analysis = agents_analysis(evidence)
    if role == "revision":
        p = agents.revise(source, analysis, {"index": 0})
        return p is not None, p
    node = {"hypothesis": {**analysis["hypotheses"][0], "tag": FIX.tag}, "predicted_effect": "fewer"}
    v = agents.judge(dict(CMP), node)
    return v == "supported", v  # the measured verdict alone would be "falsified"


def agents_analysis(evidence):
    from adapt.analysis import analyse
    from adapt.llm_schema import analysis
    return {**analyse(evidence), **analysis(HYP)}


CASES = {  # name: (script for the role, answered, statuses)
    "good": (lambda r: [reply(GOOD[r])], True, ["ok"]),
    "fenced": (lambda r: [reply(GOOD[r], fence=True)], True, ["ok"]),
    "no_usage": (lambda r: [reply(GOOD[r], usage=None)], True, ["ok"]),
    "malformed_then_good": (lambda r: [reply("{not json"), reply(GOOD[r])], True, ["malformed", "ok"]),
    "malformed": (lambda r: [reply("{not json")], False, ["malformed"] * 3),
    "null_content": (lambda r: [null_content()], False, ["null_content"] * 3),
    "wrong_types": (lambda r: [reply(WRONG[r])], False, ["invalid"] * 3),
    "empty_choices": (lambda r: [empty_choices()], False, ["empty_choices"] * 3),
    "http_401": (lambda r: [http_error(401)], False, ["http_401"]),
    "http_429_retry_after": (lambda r: [http_error(429, {"Retry-After": "0.25"}), reply(GOOD[r])], True,
                             ["http_429", "ok"]),
    "http_500": (lambda r: [http_error(500)], False, ["http_500"] * 3),
    "slow": (lambda r: [reply(GOOD[r], delay=1.5)], False, ["timeout"] * 3),
}


@pytest.mark.parametrize("role", ["analysis", "revision", "assessment"])
@pytest.mark.parametrize("case", list(CASES))
def test_every_fault_in_every_role(server, tmp_path, evidence, source, role, case):
    script, answered, statuses = CASES[case]
    server.set(*script(role))
    agents = _agents(server, tmp_path)
    t0 = time.monotonic()
    got, out = _run_role(role, agents, evidence, source)
    assert got == answered, out
    assert time.monotonic() - t0 < 4.0
    lines = _lines(tmp_path)
    assert [x["status"] for x in lines] == statuses and all(x["role"] == role for x in lines)
    assert len(server.requests) == len(statuses) and all(q["body"]["max_tokens"] == 256 for q in server.requests)
    s = summarize_calls(tmp_path / "calls.jsonl")
    assert s == agents.chat.log.summary()
    assert s["calls"] == 1 and s["failed_calls"] == int(not answered)
    assert sum(s["failures"].values()) == sum(x != "ok" for x in statuses)
    if answered:
        assert agents.failures == []
    else:  # recorded, with the reason, where the loop and the log can see it
        (failure,) = agents.failures
        assert failure.startswith(f"{role}: ") and lines[-1]["error"][:40] in failure
        if role == "analysis":
            assert agents.revise(source, out, {"index": 0}) is None
            assert "no hypotheses" in agents.last_abstain and lines[-1]["error"][:40] in agents.last_abstain
        if role == "revision":
            assert lines[-1]["error"][:40] in agents.last_abstain
    if case == "no_usage":
        assert lines[0]["tokens_estimated"] and s["estimated_tokens"] == s["total_tokens"] > 0
    if case == "http_429_retry_after":
        assert lines[1]["wait_s"] == pytest.approx(0.25)
    if role == "revision" and answered:
        assert out["edits"] == [list(e) for e in FIX.edits] and out["hypothesis"]["tag"] == FIX.tag
    text = (tmp_path / "calls.jsonl").read_text()
    assert KEY not in text and "Bearer" not in text


@pytest.mark.parametrize("bad,why", [
    ({**REV, "edits": [{"old": "this text is not in the harness", "new": f"x  # {FIX.tag}"}]}, "exactly once"),
    ({**REV, "tag": "never_written"}, "tag"),
    ({**REV, "hypothesis_index": 4}, "hypothesis_index"),
    ({**REV, "edits": []}, "edits"),
])
def test_an_edit_that_does_not_apply_is_retried_then_abstains(server, tmp_path, evidence, source, bad, why):
    server.set(reply(bad))
    agents = _agents(server, tmp_path, retries=1)
    assert agents.revise(source, agents_analysis(evidence), {"index": 0}) is None
    lines = _lines(tmp_path)
    assert [x["status"] for x in lines] == ["invalid", "invalid"] and why in lines[0]["error"]
    assert why in agents.last_abstain and agents.failures[0].startswith("revision: ")
    # the retry showed the model its reply and why it was rejected
    assert "rejected" in server.requests[1]["body"]["messages"][-1]["content"]


def test_a_bad_edit_then_a_good_one_is_a_proposal(server, tmp_path, evidence, source):
    server.set(reply({**REV, "edits": [{"old": "nowhere in the file", "new": FIX.tag}]}), reply(REV))
    agents = _agents(server, tmp_path)
    assert agents.revise(source, agents_analysis(evidence), {"index": 0})["revision"] == "confirm-twice#0"
    assert [x["status"] for x in _lines(tmp_path)] == ["invalid", "ok"]


def test_the_model_abstaining_says_why(server, tmp_path, evidence, source):
    server.set(reply({"abstain": True, "reason": "every hypothesis was tried"}))
    agents = _agents(server, tmp_path)
    assert agents.revise(source, agents_analysis(evidence), {"index": 0}) is None
    assert "every hypothesis was tried" in agents.last_abstain and agents.failures == []


@pytest.mark.parametrize("usage", [(200, 256), None])
def test_spend_cap_is_checked_before_each_call(server, tmp_path, evidence, usage):
    server.set(reply(HYP, usage=usage))
    cap, max_tokens = 4000, 256
    agents = _agents(server, tmp_path, max_tokens=max_tokens, max_tokens_total=cap)
    for _ in range(30):
        if not agents.analyse(evidence, set(), None)["hypotheses"]:
            break
    lines = _lines(tmp_path)
    assert lines[-1]["status"] == "refused_by_cap" and "spend cap of 4000" in agents.failures[-1]
    assert len(server.requests) == len(lines) - 1  # the refused call was never sent
    # the server bills no more than the estimate here, so the cap holds exactly (the bound: + max_tokens)
    assert agents.chat.spent <= cap
    s = summarize_calls(tmp_path / "calls.jsonl")
    assert s["failures"] == {"refused_by_cap": 1} and s["total_tokens"] == agents.chat.spent


def test_an_over_reported_call_stops_all_further_calls(server, tmp_path, evidence):
    server.set(reply(HYP, usage=(401_000, 256)))
    agents = _agents(server, tmp_path, max_tokens_total=100_000)
    assert agents.analyse(evidence, set(), None)["hypotheses"]  # it could not be known before the call
    assert not agents.analyse(evidence, set(), None)["hypotheses"]
    assert [x["status"] for x in _lines(tmp_path)] == ["ok", "refused_by_cap"] and len(server.requests) == 1


def test_a_cap_below_one_call_is_a_clear_error(server, tmp_path):
    with pytest.raises(ValueError, match=r"spend cap \(500 tokens\) is below one call's max_tokens \(4096\)"):
        LLMAgents(AdaptConfig(), None, server.url, "m", None, max_tokens_total=500)


def test_cli_options_reach_the_client(server, tmp_path):
    from adapt.cli import _agents as make_agents
    from adapt.cli import build_parser
    args = build_parser().parse_args(["--agents", "llm", "--base-url", server.url, "--model", "m",
                                      "--llm-timeout", "3", "--llm-retries", "0", "--llm-max-tokens", "300"])
    agents = make_agents(args, AdaptConfig(), None, tmp_path / "r0" / "calls.jsonl")
    assert (agents.chat.timeout_s, agents.chat.retries, agents.chat.max_tokens) == (3.0, 0, 300)
    assert agents.chat.log.path == tmp_path / "r0" / "calls.jsonl"


def test_report_summarises_agent_and_reasoner_calls(server, tmp_path, evidence):
    from adapt.report import calls_rows, write_report
    out = tmp_path / "run"
    r0 = out / "restart_0"
    (r0 / "adapt" / "c00").mkdir(parents=True)
    (r0 / "graph.json").write_text(json.dumps({"nodes": [{"index": 0, "status": "evaluated", "depth": 0,
                                                          "parent": None, "adapt": {"success_rate": 0.5}}],
                                               "selected": 0}))
    (out / "selected.json").write_text(json.dumps({"suite": "navila-lh", "success_rate": 0.5, "success_rate_sd": 0.0,
                                                   "restarts": [{"restart": 0, "candidate": 0, "revision_chain": [],
                                                                 "adapt_success_rate": 0.5, "success_rate": 0.5,
                                                                 "wall_seconds": 1.0}]}))
    server.set(http_error(500), reply(HYP))
    agents = LLMAgents(AdaptConfig(), None, server.url, "m", None, calls_path=r0 / "calls.jsonl", backoff_s=0.01)
    agents.analyse(evidence, set(), None)
    batch = '{"call": "x-1", "role": "goal_status", "attempt": 1, "status": "timeout", "wait_s": 0.5}\n'
    for c in ("c00", "c01"):  # one batch's reasoner calls, in each of its candidates' folders
        (r0 / "adapt" / c).mkdir(parents=True, exist_ok=True)
        (r0 / "adapt" / c / "calls.jsonl").write_text(batch)
    rows = {who: s for _, who, s in calls_rows(out)}
    assert rows["agents"]["calls"] == 1 and rows["agents"]["failures"] == {"http_500": 1}
    assert rows["reasoner"]["calls"] == 1 and rows["reasoner"]["failures"] == {"timeout": 1}
    page = write_report(out).read_text()
    assert "LLM and reasoner calls" in page and "http_500 1" in page and "timeout 1" in page
