import hashlib
import json

import numpy as np
import pytest

from envs_mjx.go2 import constants as C
from envs_mjx.go2 import suite
from envs_mjx.go2.language import parse_instruction
from envs_mjx.go2.layouts import check_layout, make_layout
from envs_mjx.go2.nav_task import episode_metrics, goal_progress


@pytest.mark.slow
def test_data_file_is_the_generator_output():
    stored = json.loads(suite.SUITE_FILE.read_text())
    assert stored == json.loads(json.dumps(suite.generate(stored["seed"])))


def test_suite_shape():
    d = suite.load()
    assert d["version"] == suite.VERSION == "navila-lh/3"
    assert len(d["instances"]) == 89
    sp = d["splits"]
    assert [len(sp[k]) for k in ("adapt", "dev", "test", "adapt-v2")] == [24, 15, 40, 10]
    assert len({i["layout"] for i in d["instances"]}) >= 6
    for inst in d["instances"]:
        assert len(inst["goals"]) >= 3
        assert any(g["hard"] for g in inst["goals"]), inst["id"]  # a leg where context matters
        assert inst["shortest_path"] > 0
        for g in inst["goals"]:  # every goal is named in the instruction, in order
            assert f"{g['color']} {g['cls']}" in inst["instruction"].lower()
        names = [f"{g['color']} {g['cls']}" for g in inst["goals"]]
        text = inst["instruction"].lower()
        assert [text.index(n) for n in names] == sorted(text.index(n) for n in names)


def test_splits_are_disjoint_and_test_families_are_unseen():
    d = suite.load()
    sp = d["splits"]
    assert set(sp) == {"adapt", "dev", "test", "adapt-v2"}
    ids = [i for s in sp.values() for i in s]
    assert len(ids) == len(set(ids)) and set(ids) == {i["id"] for i in d["instances"]}
    layout_of = {i["id"]: i["layout"] for i in d["instances"]}
    family = {lay["name"]: lay["family"] for lay in d["layouts"]}
    layouts = {k: {layout_of[i] for i in v} for k, v in sp.items()}
    families = {k: {family[n] for n in v} for k, v in layouts.items()}
    assert not families["test"] & (families["adapt"] | families["dev"])  # no test room graph seen before
    assert not layouts["dev"] & layouts["adapt"]  # dev: separate layouts
    assert not layouts["adapt"] & (layouts["adapt-v2"] | layouts["test"])  # version 3's adapt: new draws
    assert len(families["test"]) >= 4
    for k, v in sp.items():  # every kind of context-heavy leg in every split
        tags = {t for i in d["instances"] if i["id"] in v for g in i["goals"] for t in g["hard"]}
        assert tags == {"out_of_view", "lookalike", "turn_door"}, (k, tags)


# sha256 of the test split's records (ids, instances, their layouts, the episode limits) in version 2,
# the version whose test tables docs/results.md reports: a suite version must leave them as they are
TEST_SPLIT_V2 = "c23a09e72831650881b14929f661b22f7b325edee0dd2b286aa28aa34f34d105"


def _test_split_digest(d: dict) -> str:
    by = {i["id"]: i for i in d["instances"]}
    test = [by[i] for i in d["splits"]["test"]]
    layouts = {lay["name"]: lay for lay in d["layouts"]}
    doc = {"ids": d["splits"]["test"], "instances": test,
           "layouts": [layouts[n] for n in sorted({i["layout"] for i in test})],
           "limits": [d["max_sim_seconds"], d["max_decisions"]]}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def test_test_split_is_version_2s():
    d = json.loads(suite.SUITE_FILE.read_text())
    assert _test_split_digest(d) == TEST_SPLIT_V2
    by = {i["id"]: i for i in d["instances"]}
    by[d["splits"]["test"][0]]["start"][2] += 1e-6  # any change to a test record shows
    assert _test_split_digest(d) != TEST_SPLIT_V2


def test_adapt_split_is_the_hard_draws_of_adapt_families():
    d = suite.load()
    by = {i["id"]: i for i in d["instances"]}
    family = {lay["name"]: lay["family"] for lay in d["layouts"]}
    insts = [by[i] for i in d["splits"]["adapt"]]
    assert {family[i["layout"]] for i in insts} == set(suite.ADAPT_V3["families"]) <= set(suite.FAMILIES["adapt"])
    assert len({i["layout"] for i in insts}) == len(suite.ADAPT_V3["families"]) * suite.ADAPT_V3["layouts_per_family"]
    for inst in insts:
        assert sum(bool(g["hard"]) for g in inst["goals"]) >= suite.ADAPT_V3["min_hard"], inst["id"]
    # version 2's records come first, unchanged: only the adaptation split is new
    assert [i["id"] for i in d["instances"][:65]] == [f"nav-{k:03d}" for k in range(65)]
    assert d["splits"]["adapt"] == [f"nav-{k:03d}" for k in range(65, 89)]


def test_leg_tags_follow_their_geometry():
    lay = {"landmarks": [{"cls": "plant", "color": "red", "center": [2.0, 0.5]}],
           "doorways": [{"color": "blue", "center": [9.0, 9.0]}]}
    goal = {"kind": "landmark", "cls": "sofa", "color": "red", "target": [4.0, 0.0]}
    assert suite._hard(lay, np.zeros(2), 0.0, goal, "") == ["lookalike"]  # ahead, a red plant beside the path
    assert suite._hard(lay, np.zeros(2), np.pi, goal, "turn around") == ["out_of_view", "lookalike"]
    door = {"kind": "doorway", "cls": "doorway", "color": "green", "target": [0.0, 3.0]}
    assert suite._hard(lay, np.zeros(2), np.pi / 2, door, "turn left") == ["turn_door"]
    assert suite._hard(lay, np.zeros(2), np.pi / 2, door, "") == []


def test_layout_fits_slots_and_rejects_overflow():
    lay = make_layout("x", "corridor", 3)
    check_layout(lay)
    lay["walls"] = lay["walls"] * 10
    with pytest.raises(ValueError, match="slots"):
        check_layout(lay)


def test_parse_instruction_clauses_and_hints():
    cl = parse_instruction("Turn left and leave the bedroom through the blue doorway, walk to the red sofa, "
                           "then stop by the green plant.")
    assert [(c.verb, c.cls, c.color, c.turn) for c in cl] == [
        ("go_through", "doorway", "blue", "left"), ("walk_to", "sofa", "red", ""),
        ("stop_by", "plant", "green", "")]
    assert parse_instruction("dance a little")[0].verb == "unknown"
    assert parse_instruction("turn right and look for the white tv stand")[0].cls == "tv stand"


def _inst():
    return {"goals": [{"point": [0.0, 0.0], "radius": 1.0}, {"point": [5.0, 0.0], "radius": 1.0}],
            "shortest_path": 5.0}


def test_metrics_success_needs_declaration_and_distance():
    path = np.array([[0.0, 3.0], [0.0, 0.0], [2.5, 0.0], [4.5, 0.0]])
    m = episode_metrics(_inst(), path, declared=True)
    assert m["success"] and m["oracle_success"]
    assert m["navigation_error"] == pytest.approx(0.5)
    assert m["path_length"] == pytest.approx(3 + 2.5 + 2)
    assert m["spl"] == pytest.approx(5.0 / 7.5)
    assert not episode_metrics(_inst(), path, declared=False)["success"]
    far = np.array([[0.0, 3.0], [5.0, 0.2], [9.0, 0.0]])
    m = episode_metrics(_inst(), far, declared=True)
    assert not m["success"] and m["oracle_success"] and m["spl"] == 0.0
    assert goal_progress(_inst(), path) == 2 and goal_progress(_inst(), far) == 0


def test_semantic_codes_roundtrip():
    from envs_mjx.go2.constants import decode_code, semantic_code
    for cls in C.CLASSES:
        for color in C.COLOR_NAMES:
            assert decode_code(semantic_code(cls, color)) == (cls, color)
