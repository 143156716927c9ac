"""The baselines (random search, SR-only hill climbing) through the same loop, on the fake world."""

import json

import pytest

from adahvla_jax.config import EnvConfig, EvalConfig, RolloutConfig
from adahvla_jax.evaluate import make_reasoner
from adahvla_jax.worlds import get_world
from adapt.edit_space import space
from adapt.loop import AdaptConfig, Restart, never_acted
from adapt.memory import AdaptationMemory
from adapt.search_agents import OFFLINE_AGENTS, offline_agents


def _run(tmp_path, name, budget=4, seed=0):
    acfg = AdaptConfig(budget=budget, repeats=1)
    ecfg = EvalConfig(env=EnvConfig(suite="fake-lh"), rollout=RolloutConfig(max_decisions=20))
    agents = offline_agents(name, acfg, make_reasoner(ecfg), seed=seed)
    initial = get_world("fake").harnesses["initial"]
    r = Restart(tmp_path / name, acfg, ecfg, initial, agents, AdaptationMemory(None), log=lambda *a: None)
    best = r.run()
    return json.loads((tmp_path / name / "graph.json").read_text()), best, initial.read_text()


@pytest.mark.parametrize("name", [pytest.param("random", marks=pytest.mark.slow), "hill"])
def test_baseline_builds_a_valid_graph_from_the_same_space(tmp_path, name):
    g, best, initial = _run(tmp_path, name)
    nodes = g["nodes"]
    free = min(sum(map(never_acted, nodes)), 4 - 1)  # children that never acted go free (budget 4)
    assert g["done"] and g["selected"] == best["index"] and len(nodes) - free == 4
    names = {e.name for e in space(initial)}
    for n in nodes[1:]:
        parent = nodes[n["parent"]]
        assert parent["status"] == "evaluated" and n["depth"] == parent["depth"] + 1
        assert n["status"] in ("evaluated", "ineligible"), n["review"]
        first = n["revision"].split("+")[0]
        assert n["revision"] in names or first.split("=")[0] in initial  # a descendant's space shrinks
        assert n["hypothesis"]["hypothesis"].startswith("none:") and n["hypothesis"]["tag"]
        if n["status"] == "evaluated":
            assert n["assessment"]["verdict"] in ("supported", "falsified", "untested")
    assert len({(n["parent"], n["revision"]) for n in nodes[1:]}) == len(nodes) - 1  # nothing proposed twice
    if name == "hill":  # each round's children extend the earliest best-by-SR candidate evaluated before it
        sr = {n["index"]: n["adapt"]["success_rate"] for n in nodes if n.get("adapt")}
        k = 1
        while k < len(nodes):
            before = [i for i in sr if i < k]
            top = max(sr[i] for i in before)
            assert nodes[k]["parent"] == min(i for i in before if sr[i] == top)
            k += next((j for j, n in enumerate(nodes[k:]) if n["parent"] != nodes[k]["parent"]), len(nodes) - k)


@pytest.mark.slow
def test_random_search_is_seeded(tmp_path):
    a, _, _ = _run(tmp_path / "a", "random", budget=3, seed=1)
    b, _, _ = _run(tmp_path / "b", "random", budget=3, seed=1)
    c, _, _ = _run(tmp_path / "c", "random", budget=3, seed=2)
    pick = lambda g: [(n["parent"], n["revision"]) for n in g["nodes"][1:]]  # noqa: E731
    assert pick(a) == pick(b) and pick(a) != pick(c)


def test_the_cli_offers_every_offline_agent():
    from adapt.cli import build_parser
    choices = next(a for a in build_parser()._actions if a.dest == "agents").choices
    assert set(OFFLINE_AGENTS) <= set(choices)
    with pytest.raises(ValueError, match="known: offline"):
        offline_agents("nope", AdaptConfig(), None)
