"""The arena-lh suites: data files are the generator's output, fixed splits, L2 dependencies."""

import collections
import json

import pytest

from envs_mjx.panda import predicates as P
from envs_mjx.panda import suite
from envs_mjx.pools import prefix_imbalance
from tests.git_history import json_at


@pytest.mark.slow
@pytest.mark.parametrize("name", suite.SUITES)
def test_data_file_is_the_generator_output(name):
    stored = json.loads(suite.suite_file(name).read_text())
    assert stored == json.loads(json.dumps(suite.generate_suite(name, stored["seed"])))


@pytest.mark.parametrize("name", suite.SUITES)
def test_suite_shape(name):
    d = suite.load(name)
    assert d["version"] == suite.version(name) and d["max_steps"] == 600 and d["control_dt"] == 0.05
    assert d["version"] == {"arena-lh-l1": "arena-lh-l1/3", "arena-lh-l2": "arena-lh-l2/4"}[name]
    assert len(d["instances"]) == 325
    old = suite.old_adapt_split(name)
    assert set(d["splits"]) == {"adapt", "dev", "test", old}
    adapt, dev, test, small = (d["splits"][k] for k in ("adapt", "dev", "test", old))
    assert (len(adapt), len(dev), len(test), len(small)) == (260, 15, 40, 10)
    ids = adapt + dev + test + small
    assert len(ids) == len(set(ids)) and set(ids) == {i["id"] for i in d["instances"]}
    text = {i["id"]: i["instruction"] for i in d["instances"]}
    assert not {text[i] for i in dev} & {text[i] for i in small + test}  # dev: separate instances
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


OLD = {"arena-lh-l1": ("76b02cb", "arena_lh_l1_v2.json"), "arena-lh-l2": ("76b02cb", "arena_lh_l2_v3.json")}


@pytest.mark.parametrize("name", suite.SUITES)
def test_new_version_keeps_every_earlier_record(name):
    commit, file = OLD[name]
    old, new = json_at(commit, f"envs_mjx/panda/data/{file}"), suite.load(name)
    assert old["version"] == f"{name}/{suite.VERSIONS[name] - 1}"
    n = len(old["instances"])
    assert new["instances"][:n] == old["instances"]  # every record, in order
    for k in ("seed", "max_steps", "control_dt"):
        assert new[k] == old[k]
    assert new["splits"]["test"] == old["splits"]["test"] and new["splits"]["dev"] == old["splits"]["dev"]
    assert new["splits"][suite.old_adapt_split(name)] == old["splits"]["adapt"]
    prefix = name[-2:]
    assert [i["id"] for i in new["instances"][n:]] == [f"{prefix}-{k:03d}" for k in range(n, len(new["instances"]))]
    assert set(new["splits"]["adapt"]) == {i["id"] for i in new["instances"][n:]}


@pytest.mark.parametrize("name", suite.SUITES)
def test_adapt_pool_is_the_test_families_on_new_scenes_in_a_balanced_order(name):
    d = suite.load(name)
    by = {i["id"]: i for i in d["instances"]}
    pool, test = d["splits"]["adapt"], d["splits"]["test"]
    assert len(pool) == suite.N_POOL >= 240  # the power analysis: a 5-point gain at 80 % needs ~230
    others = {suite.scene(by[i]) for k, v in d["splits"].items() if k != "adapt" for i in v}
    assert not {suite.scene(by[i]) for i in pool} & others  # scenes no test, dev or earlier adapt instance has
    texts = {by[i]["instruction"] for k, v in d["splits"].items() if k != "adapt" for i in v}
    assert not {by[i]["instruction"] for i in pool} & texts  # nor a task one of them has
    fam = {i: suite.pool_family(by[i]) for i in pool}
    test_families = {suite.pool_family(by[i]) for i in test}
    assert set(fam.values()) == test_families  # only (and all of) the test split's families
    assert test_families == ({"2-skill", "3-skill"} if name.endswith("l1") else
                             {"drawer_in", "drawer_out", "swap", "clear_stack", "chain_drawer"})
    assert prefix_imbalance(pool, fam) < 1  # any prefix: each family within one instance of its share
    share = collections.Counter(fam.values())
    assert min(share.values()) >= 0.05 * len(pool)
    assert pool != sorted(pool)


def test_pool_family_reads_the_workflow_kind():
    import numpy as np
    kinds = {}
    for k in range(400):  # the generator's own kind, as _l2 draws it, against what the record shows
        if len(kinds) == 5 and k >= 100:
            break
        rng = np.random.default_rng(k)
        state = rng.bit_generator.state
        inst = suite.make_instance("arena-lh-l2", rng, "x")
        if inst is None:
            continue
        rng.bit_generator.state = state
        suite._pick_objects(rng)
        kind = ["drawer_in", "drawer_out", "swap", "clear_stack", "chain_drawer"][rng.integers(5)]
        assert suite.pool_family(inst) == kind
        kinds[kind] = True
    assert len(kinds) == 5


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
