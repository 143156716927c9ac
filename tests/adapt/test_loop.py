"""The adaptation loop on a small budget: graph, attribution, test isolation, resume, llm path."""

import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

from adahvla_jax.config import EnvConfig, EvalConfig, RolloutConfig
from adahvla_jax.evaluate import make_reasoner
from adahvla_jax.worlds import get_world, load_suite
from adapt.catalogue import BY_NAME
from adapt.edit_space import space
from adapt.loop import AdaptConfig, Restart, never_acted
from adapt.memory import AdaptationMemory
from adapt.search_agents import RankedAgents

ROOT = Path(__file__).resolve().parents[2]


def _cfgs(budget=3):
    acfg = AdaptConfig(budget=budget, repeats=1)
    ecfg = EvalConfig(env=EnvConfig(suite="fake-lh"), rollout=RolloutConfig(max_decisions=20))
    return acfg, ecfg


class Spy(RankedAgents):
    def __init__(self, *a):
        super().__init__(*a)
        self.seen = []

    def analyse(self, evidence_dir, tried, memory):
        out = super().analyse(evidence_dir, tried, memory)
        self.seen.append(("analyse", str(evidence_dir), json.dumps(out)))
        return out

    def revise(self, source, analysis, parent):
        self.seen.append(("revise", source, json.dumps(analysis)))
        return super().revise(source, analysis, parent)

    def judge(self, cmp, node):
        self.seen.append(("judge", json.dumps(cmp), ""))
        return super().judge(cmp, node)


def test_offline_loop_builds_a_graph_and_never_shows_test_results(tmp_path):
    acfg, ecfg = _cfgs()
    agents = Spy(acfg, make_reasoner(ecfg))
    r = Restart(tmp_path / "r0", acfg, ecfg, get_world("fake").harnesses["initial"], agents, AdaptationMemory(tmp_path / "mem"))
    best = r.run()
    g = json.loads((tmp_path / "r0" / "graph.json").read_text())
    free = min(sum(map(never_acted, g["nodes"])), 3 - 1)  # children that never acted go free (budget 3)
    assert 2 <= len(g["nodes"]) - free <= 3 and g["done"] and g["selected"] == best["index"]
    child = g["nodes"][1]
    initial = get_world("fake").harnesses["initial"].read_text()
    assert child["parent"] == 0 and child["revision"] in {e.name for e in space(initial)} and child["review"]["eligible"]
    assert child["hypothesis"]["indicator"] and child["hypothesis"]["falsifier"] and child["predicted_effect"]
    a = child["assessment"]
    assert a["verdict"] in ("supported", "falsified", "untested") and a["n"] == len(load_suite("fake-lh")["splits"]["adapt"])
    assert a["n_gated"] <= a["n_triggered"] <= a["n"]
    assert (tmp_path / "mem" / "memory.jsonl").read_text().count("\n") == len(g["nodes"]) - 1
    test_ids = set(load_suite("fake-lh")["splits"]["test"])
    for kind, first, second in agents.seen:
        if kind == "analyse":
            assert Path(first).is_relative_to(tmp_path / "r0" / "adapt")
        blob = first + second
        assert not any(f'"{i}"' in blob or f"/{i}/" in blob for i in test_ids), f"{kind} saw a test instance"
    assert not (tmp_path / "r0" / "test").exists()


def _adapt_cmd(out, budget=4):
    return [sys.executable, "-m", "adahvla_jax.adapt", "--world", "tests.fake_world:WORLD", "--suite", "fake-lh",
            "--out", str(out), "--budget", str(budget),
            "--repeats", "1", "--test-repeats", "1", "--report-test-repeats", "0"]


def _graph_summary(out):
    g = json.loads((out / "restart_0" / "graph.json").read_text())
    return [(n["index"], n["parent"], n["revision"], n["digest"], n["status"],
             n["adapt"] and n["adapt"]["success_rate"], n["assessment"] and n["assessment"]["verdict"])
            for n in g["nodes"]], g["selected"]


@pytest.mark.slow
def test_kill_and_resume_equals_an_uninterrupted_run(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    full = tmp_path / "full"
    subprocess.run(_adapt_cmd(full), check=True, env=env, capture_output=True, timeout=900)
    cut = tmp_path / "cut"
    p = subprocess.Popen(_adapt_cmd(cut), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                         start_new_session=True)
    graph = cut / "restart_0" / "graph.json"
    deadline = time.time() + 600
    while time.time() < deadline:  # kill once two candidates are evaluated
        if graph.exists():
            try:
                g = json.loads(graph.read_text())
            except json.JSONDecodeError:
                g = {"nodes": []}
            if sum(n["status"] == "evaluated" for n in g["nodes"]) >= 2:
                break
        time.sleep(0.2)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    done = {n["index"] for n in json.loads(graph.read_text())["nodes"] if n["status"] == "evaluated"}
    stamps = {f: f.stat().st_mtime_ns for i in done for f in (cut / "restart_0" / "adapt" / f"c{i:02d}" / "evidence").glob("*")}
    subprocess.run([sys.executable, "-m", "adahvla_jax.adapt", "--resume", str(cut)], check=True, env=env,
                   capture_output=True, timeout=900)
    assert _graph_summary(cut) == _graph_summary(full)
    assert all(f.stat().st_mtime_ns == t for f, t in stamps.items()), "an evaluated candidate was re-run"
    a, b = json.loads((full / "selected.json").read_text()), json.loads((cut / "selected.json").read_text())
    assert a["success_rate"] == b["success_rate"]


class _FakeLLM(BaseHTTPRequestHandler):
    script: dict = {}
    calls: list = []

    def log_message(self, *a):
        pass

    def do_POST(self):
        body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
        role = json.loads(body["messages"][1]["content"])["role"]  # [-1] may be a retry's feedback
        _FakeLLM.calls.append((role, self.headers.get("Authorization")))
        queue = _FakeLLM.script[role]
        kind, content = queue.pop(0) if len(queue) > 1 else queue[0]
        if kind == "sleep":
            time.sleep(content)
            content = "{}"
        text = content if isinstance(content, str) else json.dumps(content)
        doc = {"choices": [{"message": {"content": text}}], "usage": {"prompt_tokens": 10, "completion_tokens": 5}}
        data = json.dumps(doc).encode()
        try:
            self.send_response(200)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)
        except BrokenPipeError:  # the client timed out first: that is the point of the test
            pass


def test_llm_agents_against_a_fake_server(tmp_path, monkeypatch):
    from adapt.llm_agents import LLMAgents
    good = BY_NAME["progress-confirm-twice"]
    hyp = {"hypotheses": [{"name": "confirm", "signature": "lost_after_advance", "mechanism": "progress",
                           "hypothesis": "single verdict advances too early",
                           "evidence": [{"rollout": "x/r0", "request_ids": [3]}],
                           "expected_effect": "fewer early advances", "indicator": "tag logged",
                           "falsifier": "no change"}]}
    _FakeLLM.script = {
        "analysis": [("ok", hyp)],
        "revision": [("ok", {"abstain": False, "hypothesis_index": 0, "tag": "x",
                             "edits": [{"old": "this text is not in the file", "new": "y"}]}),
                     ("ok", {"abstain": False, "hypothesis_index": 0, "tag": good.tag, "predicted_effect": "+",
                             "edits": [{"old": o, "new": n} for o, n in good.edits]}),
                     ("ok", "{not json"), ("ok", "{not json"), ("ok", "{not json"), ("ok", "{not json")],
        "assessment": [("sleep", 3.0)],
    }
    _FakeLLM.calls = []
    server = ThreadingHTTPServer(("127.0.0.1", 0), _FakeLLM)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    monkeypatch.delenv("http_proxy", raising=False)
    monkeypatch.delenv("HTTP_PROXY", raising=False)
    try:
        acfg, ecfg = _cfgs(budget=5)
        agents = LLMAgents(acfg, make_reasoner(ecfg), f"http://127.0.0.1:{server.server_port}/v1",
                           "fake-model", "sk-test-secret", timeout_s=1.0, retries=1, backoff_s=0.01,
                           calls_path=tmp_path / "r0" / "calls.jsonl")
        r = Restart(tmp_path / "r0", acfg, ecfg, get_world("fake").harnesses["initial"], agents, AdaptationMemory(None))
        r.run()
    finally:
        server.shutdown()
    g = json.loads((tmp_path / "r0" / "graph.json").read_text())
    statuses = [(n["status"], n["review"]["reason"]) for n in g["nodes"][1:]]
    # the edit that does not apply is rejected and retried (the model is told why): the good one is c01
    assert statuses[0][0] == "evaluated" and "eligible" in statuses[0][1]
    calls = [json.loads(line) for line in (tmp_path / "r0" / "calls.jsonl").read_text().splitlines()]
    assert any(c["role"] == "revision" and c["status"] == "invalid" and "exactly once" in c["error"] for c in calls)
    assert any(c["role"] == "revision" and c["status"] == "malformed" for c in calls)
    assert any(c["role"] == "assessment" and c["status"] == "timeout" for c in calls)
    assert any("revision" in f for f in agents.failures)  # the malformed replies, recorded
    assert any("assessment" in f for f in agents.failures)  # the timeout, recorded
    assert g["nodes"][1]["assessment"]["verdict"] in ("supported", "falsified", "untested")
    assert all(auth == "Bearer sk-test-secret" for _, auth in _FakeLLM.calls)
    assert agents.chat.usage["requests"] >= len(_FakeLLM.calls) and agents.chat.usage["prompt_tokens"] > 0
    for f in (tmp_path / "r0").rglob("*"):
        if f.is_file():
            assert b"sk-test-secret" not in f.read_bytes(), f"the API key leaked into {f}"
    assert "sk-test-secret" not in repr(agents.chat)


def _arm_rollout(reached, holds, declared=True):
    rec = {"R": 0, "handoff": {"progress": "complete", "goal_index": len(reached) - 1, "mechanisms": [],
                               "query": "", "stop": declared}}
    m = {"success": False, "declared_complete": declared, "stages_done": sum(reached),
         "stage_reached": reached, "stage_holds": holds}
    return {"records": [rec], "outcome": {"status": "completed", "metrics": m}}


def test_analysis_tells_a_skipped_stage_from_an_undone_one_and_proposes_their_fixes():
    from adapt.analysis import rollout_events
    from adapt.catalogue import CATALOGUE
    assert rollout_events(_arm_rollout([False, True], [False, True]))[1] == "stage_skipped"
    assert rollout_events(_arm_rollout([True, True], [False, True]))[1] == "stage_undone"
    assert rollout_events(_arm_rollout([True, False], [True, False]))[1] == "premature_completion"
    # the navigation world reports no stages: a declared miss stays a premature completion
    nav = _arm_rollout([True], [True])
    del nav["outcome"]["metrics"]["stage_reached"]
    assert rollout_events(nav)[1] == "premature_completion"
    aimed = [r.name for r in CATALOGUE if r.signature == "stage_skipped"]
    also = [r.name for r in CATALOGUE if "stage_skipped" in r.also]
    assert aimed == ["arm-progress-confirm-twice"] and "arm-completion-checks-earlier-stages" in also


def _summary(restart):
    return [(n["index"], n["parent"], n["revision"], n["digest"], n["status"], n["review"],
             n["adapt"] and n["adapt"]["success_rate"], n["assessment"] and n["assessment"]["verdict"])
            for n in restart.graph.nodes]


def _restarts(root, agents="offline", n=3, suite="fake-lh"):
    from adapt.search_agents import offline_agents
    acfg = AdaptConfig(budget=3, repeats=1)
    base = EvalConfig(env=EnvConfig(suite=suite), rollout=RolloutConfig(max_decisions=20))
    out = []
    for k in range(n):
        cfg = replace(base, rollout=replace(base.rollout, seed=k))
        reasoner = make_reasoner(cfg, seed=k)
        out.append(Restart(root / f"restart_{k}", acfg, cfg, get_world(base_world(suite)).harnesses["initial"],
                           offline_agents(agents, acfg, reasoner, seed=k), AdaptationMemory(root / f"mem_{k}"),
                           log=lambda *_: None))
    return out


def base_world(suite):
    from adahvla_jax.worlds import world_of
    return world_of(suite).name


@pytest.mark.slow
def test_lockstep_restarts_search_as_one_after_another(tmp_path):
    """Batching every restart's round (smoke rollouts, scoring) changes nothing: each restart, with
    its own seed and reasoner, builds the same graph and selects the same candidate as alone."""
    from adapt.loop import run_restarts
    alone = []
    for r in _restarts(tmp_path / "alone"):
        best = run_restarts([r], r.log)[0]
        alone.append((_summary(r), best["index"]))
    together = _restarts(tmp_path / "together")
    bests = run_restarts(together, lambda *_: None)
    assert [(_summary(r), b["index"]) for r, b in zip(together, bests)] == alone
    assert any(len(s) > 1 for s, _ in alone)  # the search proposed something


def test_an_edit_that_gives_an_existing_candidate_again_costs_no_rollout(tmp_path):
    """A proposal whose program (its AST: comments and layout aside) is already a candidate of the
    restart, e.g. a swap back to an earlier sibling, is recorded on the parent as tried and the
    agent asked again; only a new program becomes a node."""
    acfg, ecfg = _cfgs(budget=4)
    src = get_world("fake").harnesses["initial"].read_text()
    line = next(ln for ln in src.splitlines(keepends=True) if ln.startswith("def step("))
    real = next(e for e in space(src) if e.changes)

    class Scripted:
        reasoner = None
        proposals = [("comment only", [[line, "# a comment changes no program\n" + line]]),
                     (real.name, [list(e) for e in real.edits])]

        def revise(self, source, analysis, parent):
            for name, edits in self.proposals:
                if name not in analysis["tried"]:
                    return {"revision": name, "edits": edits, "hypothesis": {"signature": ""}}
            return None

    r = Restart(tmp_path / "r0", acfg, ecfg, get_world("fake").harnesses["initial"], Scripted(),
                AdaptationMemory(tmp_path / "mem"), log=lambda *_: None)
    from adapt.loop import _shape
    known = {_shape(src): 0}
    proposal, child, error = r._revise(r.graph.nodes[0], {"tried": []}, known)
    assert proposal["revision"] == real.name and not error and _shape(child) != _shape(src)
    assert r.graph.nodes[0]["duplicates"] == ["comment only"]
    assert "comment only" in r.graph.tried(r.graph.nodes[0])


class _NoOps(RankedAgents):
    """Proposes ``inert`` children that never change a decision (an unused function each: a new
    program every time), then the space's first untried value edit."""

    def __init__(self, acfg, reasoner, inert: int):
        super().__init__(acfg, reasoner)
        self.inert, self.k = inert, 0

    def revise(self, source, analysis, parent):
        line = next(ln for ln in source.splitlines(keepends=True) if ln.startswith("def step("))
        self.k += 1
        if self.k <= self.inert:
            edits = [[line, f"def _unused_{self.k}():\n    return {self.k}\n\n\n" + line]]
            name = f"unused {self.k}"
        else:
            e = next(e for e in space(source) if e.changes and e.name not in analysis["tried"])
            edits, name = [list(x) for x in e.edits], e.name
        return {"revision": name, "edits": edits,
                "hypothesis": {"signature": "", "hypothesis": "scripted", "mechanism": "progress"}}


@pytest.mark.parametrize("inert, nodes", [(1, 3), (5, 3)])
def test_a_child_that_never_acted_does_not_count_against_the_budget(tmp_path, inert, nodes):
    """A child whose shadow parent decided as it did on every rollout tested nothing: the budget
    (2: the initial and one child) still gets a child that acts; at most budget - 1 go free."""
    from adapt.loop import never_acted
    acfg, ecfg = _cfgs(budget=2)
    acfg = replace(acfg, children_per_leaf=1, width=1)
    r = Restart(tmp_path / "r0", acfg, ecfg, get_world("fake").harnesses["initial"],
                _NoOps(acfg, make_reasoner(ecfg), inert), AdaptationMemory(tmp_path / "mem"), log=lambda *_: None)
    r.run()
    g = r.graph.nodes
    assert len(g) == nodes and never_acted(g[1]) and g[1]["assessment"]["n"] > 0
    assert r.spent() == 2
    if inert == 1:
        assert not g[2]["revision"].startswith("unused") and g[2]["assessment"]["n_triggered"] > 0
    else:
        assert all(never_acted(n) for n in g[1:])  # only budget - 1 free: the restart ends


def test_a_design_run_rolls_out_nothing_held_out(tmp_path):
    out = tmp_path / "design"
    p = subprocess.run(_adapt_cmd(out, budget=2) + ["--design"], capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert p.returncode == 0, p.stderr
    sel = json.loads((out / "selected.json").read_text())
    assert sel["design"] and sel["split"] == "adapt" and "reference" not in sel and "success_rate" not in sel
    assert all("test" not in r and r["adapt"]["n"] > 0 for r in sel["restarts"])
    assert not (out / "restart_0" / "test").exists() and not (out / "baselines").exists()
    assert "held-out" not in p.stdout.replace("no held-out test", "") and "Design run" in (out / "report.html").read_text()
    refused = subprocess.run(_adapt_cmd(tmp_path / "x") + ["--design", "--report-test-repeats", "1"],
                             capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert refused.returncode == 2 and "--design" in refused.stderr
