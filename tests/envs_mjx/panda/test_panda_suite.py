"""The arena-lh suites: data files are the generator's output, fixed splits, L2 dependencies."""

import json

import pytest

from envs_mjx.panda import predicates as P
from envs_mjx.panda import suite


@pytest.mark.slow
@pytest.mark.parametrize("name", suite.SUITES)
def test_data_file_is_the_generator_output(name):
    stored = json.loads(suite.suite_file(name).read_text())
    assert stored == json.loads(json.dumps(suite.generate(name, stored["seed"])))


@pytest.mark.parametrize("name", suite.SUITES)
def test_suite_shape(name):
    d = suite.load(name)
    assert d["version"] == suite.version(name) and d["max_steps"] == 600 and d["control_dt"] == 0.05
    assert len(d["instances"]) == 65
    adapt, dev, test = d["splits"]["adapt"], d["splits"]["dev"], d["splits"]["test"]
    assert (len(adapt), len(dev), len(test)) == (10, 15, 40)
    assert not set(adapt) & set(test) and not set(dev) & (set(adapt) | set(test))
    assert set(adapt) | set(dev) | set(test) == {i["id"] for i in d["instances"]}
    text = {i["id"]: i["instruction"] for i in d["instances"]}
    assert not {text[i] for i in dev} & {text[i] for i in adapt + test}  # dev: separate instances
    for inst in d["instances"]:
        assert len(inst["stages"]) >= 2 and inst["goal"]
        P.compile_goals(inst)  # fits the fixed tables
        names = {o["name"] for o in inst["objects"]}
        assert len(names) == 6
        for s in inst["stages"]:
            for term in s["goal"]:
                term = term[1] if term[0] == "Not" else term
                if len(term) > 1:
                    assert term[1] in names and term[1] in inst["instruction"]


def test_l1_chains_independent_skills():
    for inst in suite.load("arena-lh-l1")["instances"]:
        assert all(s["requires"] == [] for s in inst["stages"])
        assert all(t[0] in ("On", "In") for t in inst["goal"])


def test_l2_has_dependencies():
    kinds = set()
    for inst in suite.load("arena-lh-l2")["instances"]:
        reqs = [r for s in inst["stages"] for r in s["requires"]]
        assert reqs, inst["id"]
        assert all(r < k for k, s in enumerate(inst["stages"]) for r in s["requires"])  # a DAG in order
        starts_inside = any(abs(o["pos"][2] - 0.03) > 0.02 or "out of" in inst["instruction"] or "off" in inst["instruction"]
                            for o in inst["objects"])
        kinds.add(("drawer" in inst["instruction"], starts_inside))
    assert len(kinds) >= 2
