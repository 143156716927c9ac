"""The final choice: among the candidates the assessment accepted (the full method), or by adaptation
score alone (the ``--select sr`` ablation and the baselines)."""

from adapt.baselines import HillClimbing, RandomSearch
from adapt.graph import RevisionGraph
from adapt.loop import AdaptConfig


def _graph(tmp_path):
    g = RevisionGraph.create(tmp_path / "graph.json", {})

    def node(parent, successes, verdict=None, race=None):
        n = g.add(parent=parent, revision=None if parent is None else f"r{len(g.nodes)}", depth=0)
        gain = 0.0 if parent is None else (successes - 10) / 20  # the lineage's estimated gain
        n["status"], n["adapt"] = "evaluated", {"successes": successes, "success_rate": successes / 20, "n": 20,
                                                "gain": gain}
        if parent is not None:
            n["assessment"] = {"verdict": verdict, "race": race, "targeted_effect": 1,
                               "overall_effect": successes - g.nodes[parent]["adapt"]["successes"]}
        return n

    node(None, 10)                                    # c0: the initial harness
    node(0, 12, "supported", "better")                # c1: accepted
    node(0, 15, "falsified", "better")                # c2: raced better, its hypothesis refuted
    node(1, 16, "supported", "inconclusive")          # c3: the highest gain, but its race was not better
    node(2, 14, "supported", "better")                # c4: supported, on a rejected parent
    node(1, 13, "untested", "futile")                 # c5: nothing attributable
    return g


def test_the_full_method_chooses_among_accepted_candidates_only(tmp_path):
    g = _graph(tmp_path)
    assert [n["index"] for n in g.accepted()] == [0, 1]
    assert g.best()["index"] == 1
    assert g.best("sr")["index"] == 3  # the ablation takes the highest estimated gain, whatever its verdict


def test_with_no_accepted_child_the_initial_harness_is_chosen(tmp_path):
    g = _graph(tmp_path)
    g.nodes[1]["assessment"]["verdict"] = "falsified"
    assert g.best()["index"] == 0


def test_the_baselines_choose_by_score_over_every_candidate(tmp_path):
    g = _graph(tmp_path)
    for agents in (RandomSearch(AdaptConfig(), None), HillClimbing(AdaptConfig(), None)):
        assert agents.select(g, AdaptConfig())["index"] == 3
