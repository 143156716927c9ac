"""The race's calls: futility at the first stage needs the rollouts where the child acted; a child
of an unaccepted parent is promoted only when better than its nearest accepted ancestor too, and
the graph accepts it as that ancestor's improvement."""

from adapt.graph import RevisionGraph
from adapt.race import MIN_ACTED, against_ancestor, decide


def _rows(n, wins=(), losses=()):
    parent = {f"i{k}": {(0, 0): 1.0 if k in losses else 0.0} for k in range(n)}
    child = {f"i{k}": {(0, 0): 1.0 if k in wins else 0.0} for k in range(n)}
    return parent, child


def test_one_lost_rollout_at_the_first_stage_is_futile_only_once_the_child_acted_often_enough():
    parent, child = _rows(24, losses=[3])
    d = decide(parent, child, 3, last=False, min_gain=0.02, acted=4, first=True)
    assert d["high"] < 0.02 and d["call"] == "continue" and d["acted"] == 4  # acting in 4 of 24 says little
    assert decide(parent, child, 3, last=False, min_gain=0.02, acted=MIN_ACTED, first=True)["call"] == "futile"
    assert decide(parent, child, 3, last=False, min_gain=0.02, acted=4)["call"] == "futile"  # later stages: as before
    assert decide(parent, child, 3, last=True, min_gain=0.02, acted=4)["call"] == "futile"


def test_a_child_that_never_acted_is_futile_at_once():
    parent, child = _rows(24)
    assert decide(parent, child, 3, last=False, min_gain=0.02, acted=0, first=True)["call"] == "futile"
    assert decide(parent, child, 3, last=False, min_gain=0.02, first=True)["call"] == "futile"  # acted unknown


def test_better_than_the_parent_but_not_than_the_accepted_ancestor_races_on():
    parent, child = _rows(72, wins=range(12))
    call = decide(parent, child, 3, last=False, min_gain=0.02, acted=20)
    assert call["call"] == "better"
    vs = decide(child, child, 3, last=False, min_gain=0.02, acted=20)  # the ancestor was as good as the child
    assert vs["call"] != "better"
    assert against_ancestor(call, 0, vs, last=False)["call"] == "continue"
    out = against_ancestor(call, 0, vs, last=True)
    assert out["call"] == "inconclusive" and out["ancestor"]["index"] == 0
    assert against_ancestor(call, 0, call, last=False)["call"] == "better"


def test_the_graph_accepts_a_child_of_an_unaccepted_parent_only_through_its_ancestor(tmp_path):
    g = RevisionGraph.create(tmp_path / "graph.json", {})
    for parent, race, verdict in ((None, None, None), (0, "inconclusive", "supported"), (1, "better", "supported")):
        n = g.add(parent=parent, revision=None if parent is None else f"r{len(g.nodes)}", depth=0)
        n["status"], n["adapt"] = "evaluated", {"gain": 0.0 if parent is None else 0.05 * len(g.nodes)}
        if parent is not None:
            n["assessment"] = {"verdict": verdict, "race": race, "targeted_effect": 1, "overall_effect": 1}
            n["race"] = [{"call": race}]
    assert [n["index"] for n in g.accepted()] == [0]  # c2 raced better than c1 only
    g.nodes[2]["race"][-1]["ancestor"] = {"index": 0, "call": "better"}
    assert [n["index"] for n in g.accepted()] == [0, 2] and g.best()["index"] == 2
    g.nodes[2]["assessment"]["verdict"] = "falsified"
    assert [n["index"] for n in g.accepted()] == [0]
