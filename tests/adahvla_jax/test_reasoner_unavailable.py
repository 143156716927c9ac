"""An evaluation whose reasoner never answers says so: in each outcome, in results.json and in
calls.jsonl (one navigation instance, a few decisions, on the C engine)."""

from __future__ import annotations

import json


from harness.llm import summarize_calls
from tests.fake_chat_server import http_error, server  # noqa: F401 - the fixture

KEY = "sk-test-eval-SECRET-777"


def test_an_evaluation_with_an_unreachable_reasoner_says_so(server, tmp_path):
    """End to end on one instance (the fake world, with the navigation world's openai reasoner):
    every ask gets HTTP 400 (refused, but not fatal as a 401 is: tests/harness/test_reasoner_fatal.py),
    the harness holds, and results.json, the outcome and calls.jsonl all say why (not '0 failed,
    failure_reasons {}')."""
    from adahvla_jax.config import EnvConfig, EvalConfig, HarnessConfig, RolloutConfig
    from adahvla_jax.evaluate import evaluate
    server.set(http_error(400))
    cfg = EvalConfig(env=EnvConfig(suite="fake-lh", backend="mujoco"), split="adapt",
                     harness=HarnessConfig(reasoner="openai", base_url=server.url, model="fake-model"),
                     rollout=RolloutConfig(repeats=1, max_decisions=4), limit=1)
    evaluate(cfg, tmp_path, api_key=KEY, show_progress=False)
    res = json.loads((tmp_path / "results.json").read_text())
    (o,) = res["per_instance"]
    n = len(server.requests)
    assert n >= 2 and o["reasoner_unavailable"] == n  # the plan at reset and one ask per decision, all refused
    assert "reasoner unavailable" in o["reason"] and "HTTP 400" in o["reason"]
    assert res["reasoner_unavailable"] == n and res["failure_reasons"]["reasoner unavailable"] == 1
    calls = res["reasoner_calls"]
    assert calls["calls"] == calls["failed_calls"] == n and calls["failures"] == {"http_400": n}
    assert summarize_calls(tmp_path / "calls.jsonl") == calls
    assert KEY not in (tmp_path / "calls.jsonl").read_text() + (tmp_path / "results.json").read_text()
