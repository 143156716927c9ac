import collections
import hashlib
import json

import numpy as np
import pytest

from envs_mjx.go2 import constants as C
from envs_mjx.go2 import suite
from envs_mjx.go2.language import parse_instruction
from envs_mjx.go2.layouts import check_layout, make_layout
from envs_mjx.go2.nav_task import episode_metrics, goal_progress
from envs_mjx.pools import balanced_order, prefix_imbalance
from tests.git_history import json_at


@pytest.mark.slow
def test_data_file_is_the_generator_output():
    stored = json.loads(suite.SUITE_FILE.read_text())
    assert stored == json.loads(json.dumps(suite.generate(stored["seed"])))


def test_suite_shape():
    d = suite.load()
    assert d["version"] == suite.VERSION == "navila-lh/4"
    assert len(d["instances"]) == 349
    sp = d["splits"]
    assert [len(sp[k]) for k in ("adapt", "adapt-ood", "dev", "test", "adapt-v2")] == [260, 24, 15, 40, 10]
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
    assert len({i["instruction"] for i in d["instances"]}) == len(d["instances"])


def _layouts_and_families(d):
    layout_of = {i["id"]: i["layout"] for i in d["instances"]}
    family = {lay["name"]: lay["family"] for lay in d["layouts"]}
    layouts = {k: {layout_of[i] for i in v} for k, v in d["splits"].items()}
    return layouts, {k: {family[n] for n in v} for k, v in layouts.items()}


def test_splits_are_disjoint_and_test_families_are_unseen():
    d = suite.load()
    sp = d["splits"]
    assert set(sp) == {"adapt", "adapt-ood", "dev", "test", "adapt-v2"}
    ids = [i for s in sp.values() for i in s]
    assert len(ids) == len(set(ids)) and set(ids) == {i["id"] for i in d["instances"]}
    assert len({lay["name"] for lay in d["layouts"]}) == len(d["layouts"])
    layouts, families = _layouts_and_families(d)
    ood = families["adapt-ood"] | families["dev"] | families["adapt-v2"]
    assert not families["test"] & ood  # no test room graph seen in tuning or out-of-family adaptation
    assert families["adapt"] == families["test"]  # the pool: the test distribution ...
    others = set().union(*(v for k, v in layouts.items() if k != "adapt"))
    assert not layouts["adapt"] & others  # ... on layouts no other split uses
    assert not layouts["dev"] & (layouts["adapt-ood"] | layouts["adapt-v2"])  # dev: separate layouts
    assert not layouts["adapt-ood"] & (layouts["adapt-v2"] | layouts["test"])  # version 3's adapt: new draws
    assert len(families["test"]) >= 4
    for k, v in sp.items():  # every kind of context-heavy leg in every split
        tags = {t for i in d["instances"] if i["id"] in v for g in i["goals"] for t in g["hard"]}
        assert tags == {"out_of_view", "lookalike", "turn_door"}, (k, tags)


def test_pool_layouts_are_new_geometry():
    d = suite.load()
    geometry = [suite._geometry(lay) for lay in d["layouts"]]
    assert len(set(geometry)) == len(geometry)  # no pool layout repeats an earlier one under a new name


# sha256 of the test split's records (ids, instances, their layouts, the episode limits) in version 2,
# the version whose test tables docs/results.md reports, and of the dev split's: a suite version must
# leave them as they are
TEST_SPLIT_V2 = "c23a09e72831650881b14929f661b22f7b325edee0dd2b286aa28aa34f34d105"
DEV_SPLIT_V2 = "b1784eecca578f4f5ead008a5cecd5469f075a92bdcdd4a3c64356c33011588f"


def _split_digest(d: dict, split: str = "test") -> str:
    by = {i["id"]: i for i in d["instances"]}
    test = [by[i] for i in d["splits"][split]]
    layouts = {lay["name"]: lay for lay in d["layouts"]}
    doc = {"ids": d["splits"][split], "instances": test,
           "layouts": [layouts[n] for n in sorted({i["layout"] for i in test})],
           "limits": [d["max_sim_seconds"], d["max_decisions"]]}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def test_test_split_is_version_2s():
    d = json.loads(suite.SUITE_FILE.read_text())
    assert _split_digest(d) == TEST_SPLIT_V2
    assert _split_digest(d, "dev") == DEV_SPLIT_V2
    by = {i["id"]: i for i in d["instances"]}
    by[d["splits"]["test"][0]]["start"][2] += 1e-6  # any change to a test record shows
    assert _split_digest(d) != TEST_SPLIT_V2


V3_COMMIT = "ef5fd56"  # the commit that wrote version 3's data file


def test_version_4_keeps_every_version_3_record():
    old, new = json_at(V3_COMMIT, "envs_mjx/go2/data/navila_lh_v3.json"), suite.load()
    assert old["version"] == "navila-lh/3"
    n, m = len(old["instances"]), len(old["layouts"])
    assert new["instances"][:n] == old["instances"] and new["layouts"][:m] == old["layouts"]
    for k in ("seed", "max_sim_seconds", "max_decisions"):
        assert new[k] == old[k]
    for k in ("dev", "test", "adapt-v2"):
        assert new["splits"][k] == old["splits"][k]
    assert new["splits"]["adapt-ood"] == old["splits"]["adapt"]
    assert new["splits"]["adapt"] and set(new["splits"]["adapt"]) == {i["id"] for i in new["instances"][n:]}
    assert [i["id"] for i in new["instances"][n:]] == [f"nav-{k:03d}" for k in range(n, len(new["instances"]))]


def test_adapt_ood_is_the_hard_draws_of_adapt_families():
    d = suite.load()
    by = {i["id"]: i for i in d["instances"]}
    family = {lay["name"]: lay["family"] for lay in d["layouts"]}
    insts = [by[i] for i in d["splits"]["adapt-ood"]]
    assert {family[i["layout"]] for i in insts} == set(suite.ADAPT_V3["families"]) <= set(suite.FAMILIES["adapt"])
    assert len({i["layout"] for i in insts}) == len(suite.ADAPT_V3["families"]) * suite.ADAPT_V3["layouts_per_family"]
    for inst in insts:
        assert sum(bool(g["hard"]) for g in inst["goals"]) >= suite.ADAPT_V3["min_hard"], inst["id"]
    assert [i["id"] for i in d["instances"][:65]] == [f"nav-{k:03d}" for k in range(65)]
    assert d["splits"]["adapt-ood"] == [f"nav-{k:03d}" for k in range(65, 89)]


def test_adapt_pool_is_the_test_families_in_a_balanced_order():
    d = suite.load()
    by = {i["id"]: i for i in d["instances"]}
    family = {lay["name"]: lay["family"] for lay in d["layouts"]}
    pool = d["splits"]["adapt"]
    fam = {i: family[by[i]["layout"]] for i in pool}
    lay = {i: by[i]["layout"] for i in pool}
    k = len(suite.POOL["families"])
    assert set(fam.values()) == set(suite.FAMILIES["test"]) == set(suite.POOL["families"])
    per_layout = collections.Counter(lay.values())
    assert len(per_layout) == k * suite.POOL["layouts_per_family"]
    assert set(per_layout.values()) == {suite.POOL["per_layout"]}  # as the test split: 4 per layout
    assert len(pool) >= 240  # the power analysis: a 5-point gain at 80 % needs ~230
    for n in range(k, len(pool) + 1, k):  # every k-th prefix holds each family equally often
        assert set(collections.Counter(fam[i] for i in pool[:n]).values()) == {n // k}, n
    assert prefix_imbalance(pool, fam) < 1 and prefix_imbalance(pool, lay) < 1
    for f in suite.POOL["families"]:  # within a family, its layouts take turns
        seq = [i for i in pool if fam[i] == f]
        assert prefix_imbalance(seq, lay) < 1, f
    assert pool != sorted(pool)  # stored shuffled, not by id


def test_balanced_order_is_seeded_and_balanced():
    items = [(f"i{j:03d}", "abc"[j % 3] if j < 90 else "a", f"g{j % 7}") for j in range(120)]
    fam = {i: f for i, f, _ in items}
    order = balanced_order(items, 5)
    assert order == balanced_order(items, 5) != balanced_order(items, 6)
    assert sorted(order) == sorted(fam) and prefix_imbalance(order, fam) < 1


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
