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
    assert d["version"] == suite.VERSION == "navila-lh/2"
    assert len(d["instances"]) == 65
    adapt, dev, test = d["splits"]["adapt"], d["splits"]["dev"], d["splits"]["test"]
    assert (len(adapt), len(dev), len(test)) == (10, 15, 40)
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
    assert set(sp) == {"adapt", "dev", "test"}
    ids = [i for s in sp.values() for i in s]
    assert len(ids) == len(set(ids)) and set(ids) == {i["id"] for i in d["instances"]}
    layout_of = {i["id"]: i["layout"] for i in d["instances"]}
    family = {lay["name"]: lay["family"] for lay in d["layouts"]}
    layouts = {k: {layout_of[i] for i in v} for k, v in sp.items()}
    families = {k: {family[n] for n in v} for k, v in layouts.items()}
    assert not families["test"] & (families["adapt"] | families["dev"])  # no test room graph seen before
    assert not layouts["dev"] & layouts["adapt"]  # dev: separate layouts
    assert len(families["test"]) >= 4
    for k, v in sp.items():  # every kind of context-heavy leg in every split
        tags = {t for i in d["instances"] if i["id"] in v for g in i["goals"] for t in g["hard"]}
        assert tags == {"out_of_view", "lookalike", "turn_door"}, (k, tags)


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
