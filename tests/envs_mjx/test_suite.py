import json

import numpy as np
import pytest

from envs_mjx.go2 import constants as C
from envs_mjx.go2 import suite
from envs_mjx.go2.language import parse_instruction
from envs_mjx.go2.layouts import check_layout, make_layout
from envs_mjx.go2.nav_task import episode_metrics, goal_progress


def test_data_file_is_the_generator_output():
    stored = json.loads(suite.SUITE_FILE.read_text())
    assert stored == json.loads(json.dumps(suite.generate(stored["seed"])))


def test_suite_shape():
    d = suite.load()
    assert d["version"] == suite.VERSION
    assert len(d["instances"]) == 50
    adapt, test = d["splits"]["adapt"], d["splits"]["test"]
    assert len(adapt) == 10 and len(test) == 40 and not set(adapt) & set(test)
    assert len({i["layout"] for i in d["instances"]}) >= 6
    for inst in d["instances"]:
        assert len(inst["goals"]) >= 3
        assert inst["shortest_path"] > 0
        for g in inst["goals"]:  # every goal is named in the instruction, in order
            assert f"{g['color']} {g['cls']}" in inst["instruction"].lower()
        names = [f"{g['color']} {g['cls']}" for g in inst["goals"]]
        text = inst["instruction"].lower()
        assert [text.index(n) for n in names] == sorted(text.index(n) for n in names)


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
