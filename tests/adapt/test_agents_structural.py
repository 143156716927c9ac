"""Structural edits (adapt.structural), the analysis's map from failure patterns to mechanism
families, and the ranked agent's use of both."""

import hashlib
from pathlib import Path

import pytest

from adapt.analysis import FAMILIES_OF, failure_signatures, family_hypotheses
from adapt.edit_space import apply_edits, space
from adapt.search_agents import rank_structural
from adapt.structural import edits, insert, units_in
from harness.mechanisms import FAMILIES, UNITS

REVISIONS = Path(__file__).resolve().parents[2] / "harness" / "revisions"


@pytest.mark.parametrize("name", ["initial_nav.py", "initial_arm.py"])
def test_every_structural_edit_leaves_a_standalone_revision(name):
    src = (REVISIONS / name).read_text()
    first = edits(src)
    assert {e.name for e in first} == {f"+{n}" for n in UNITS}  # every unit, inserted into the base
    child = apply_edits(src, insert(src, "completion.trust_vla_stop").edits)
    child = apply_edits(child, insert(child, "recovery.backtrack_to_checkpoint").edits)
    more = edits(child)
    kinds = {e.name[0] if e.name[0] in "+-" else ("swap" if "->" in e.name else "tune") for e in more}
    assert kinds == {"+", "-", "swap", "tune"}
    digests = set()
    for e in more:
        out = apply_edits(child, e.edits)
        compile(out, e.name, "exec")
        assert e.mechanism in FAMILIES
        assert e.tag in out if not e.name.startswith("-") else f"_Removed({UNITS[e.name[1:]].__name__}(" in out
        digests.add(hashlib.sha256(out.encode()).hexdigest())
    assert len(digests) == len(more)
    # tuning only touches units the lineage inserted, and swaps stay within a family
    assert all(e.name.split(".")[0] + "." + e.name.split(".")[1].split("=")[0] in
               {"completion.trust_vla_stop", "recovery.backtrack_to_checkpoint"} or "->" in e.name or e.name[0] in "+-"
               for e in more)
    assert all(UNITS[e.name.split("->")[0]].FAMILY == UNITS[e.name.split("->")[1]].FAMILY for e in more if "->" in e.name)
    tuned = next(e for e in more if e.name == "completion.trust_vla_stop.stalled_boundaries=9")
    assert units_in(apply_edits(child, tuned.edits))[0]["params"] == {"stalled_boundaries": 9}


def test_value_edits_still_apply_to_a_composed_revision():
    src = (REVISIONS / "initial_nav.py").read_text()
    child = apply_edits(src, insert(src, "recovery.scan_in_place").edits)
    values = [e for e in space(child) if e.changes]
    assert len(values) == len([e for e in space(src) if e.changes])
    e = next(x for x in values if x.name == "confirm_boundaries=2")
    out = apply_edits(child, e.edits)
    assert "mechanisms.append('progress:confirm_boundaries')" in out and "def _base_step(" in out


def _doc(success=False, stopped=True, moving=False, n=12, evidence="the mark is not in view", declared=False):
    recs = [{"R": k, "pose": [0.1 * k if moving else 1.0, 2.0, 0.0],
             "vla_actions": ["stop"] if stopped else ["forward 75cm"],
             "handoff": {"progress": "hold", "stop": False, "goal_index": 1, "mode": "recover" if k > 3 else "execute",
                         "query": "q", "evidence": f"R_{k}: {evidence}", "mechanisms": []}} for k in range(n)]
    return {"key": "c/x/r0", "records": recs,
            "outcome": {"status": "timeout", "metrics": {"success": success, "declared_complete": declared}}}


def test_failure_patterns_come_from_what_the_logs_show():
    sigs = dict(failure_signatures(_doc()))
    assert {"stall", "repeated_question", "disagreement", "lost_target"} <= set(sigs)
    assert sigs["stall"] == [7, 8, 9, 10, 11]  # the request ids where it shows
    moving = {s for s, _ in failure_signatures(_doc(stopped=False, moving=True, evidence="x"))}
    assert "stall" not in moving and "disagreement" not in moving
    assert failure_signatures(_doc(success=True)) == []
    assert [s for s, _ in failure_signatures(_doc(n=3, declared=True))] == ["premature_stop"]
    assert "rolled_back" not in sigs
    doc = _doc()
    for k in (5, 9):  # sent back to an earlier goal twice, then out of time
        doc["records"][k]["handoff"]["progress"] = "rollback"
    assert dict(failure_signatures(doc))["rolled_back"] == [5, 9]
    doc["outcome"]["metrics"]["declared_complete"] = True  # declared in the end: another pattern
    assert "rolled_back" not in dict(failure_signatures(doc))


def test_the_analysis_maps_patterns_to_families_never_to_an_edit():
    obs = {"failure_counts": {"stall": 3, "premature_stop": 1}, "failure_weights": {"stall": 1.5, "premature_stop": 1.0},
           "failure_refs": {"stall": [{"rollout": "a", "request_ids": [4]}]}}
    hyps = family_hypotheses(obs)
    assert {h["mechanism"] for h in hyps} <= set(FAMILIES)
    assert hyps[0]["signature"] == "stall" and hyps[0]["mechanism"] == "recovery" and hyps[0]["weight"] == 1.5
    names = {n for n in UNITS} | {e.name for e in space((REVISIONS / "initial_nav.py").read_text())}
    text = repr(FAMILIES_OF) + repr(hyps)
    assert not any(n in text for n in names if len(n) > 6)
    assert all(h["weight"] == 1.0 and not h["evidence"] for h in family_hypotheses(obs, merged=True))


def test_structural_ranking_follows_the_families_and_what_was_measured():
    src = (REVISIONS / "initial_nav.py").read_text()
    units = [e for e in space(src) if not e.changes]
    stall = family_hypotheses({"failure_counts": {"stall": 4}, "failure_weights": {"stall": 4.0}, "failure_refs": {}})
    top = rank_structural(units, stall)[0][1]
    assert top.mechanism == "recovery"
    early = family_hypotheses({"failure_counts": {"premature_stop": 4}, "failure_weights": {"premature_stop": 4.0},
                               "failure_refs": {}})
    assert rank_structural(units, early)[0][1].mechanism == "completion"
    # a unit that lost rollouts when inserted falls below the others of its family
    lost = [{"revision": f"+{top.name[1:]}", "verdict": "falsified", "targeted_effect": -6}]
    after = rank_structural(units, stall, assessed=lost)
    assert after[0][1].name != top.name and after[0][1].mechanism == "recovery"
    mine = next(s for s, e in after if e.name == top.name)
    assert mine == -6.0  # inserted again elsewhere: only what was measured counts for it
    assert mine < next(s for s, e in rank_structural(units, stall) if e.name == top.name) - 5
    assert all(mine < s for s, e in after if e.mechanism == "recovery" and e.name.startswith("+") and e.name != top.name)


def test_random_and_hill_draw_from_the_same_structural_space():
    from adapt.baselines import RandomSearch
    from adapt.loop import AdaptConfig
    src = (REVISIONS / "initial_nav.py").read_text()
    agent = RandomSearch(AdaptConfig(), None, seed=0)
    import adapt.baselines as B
    full = space(src)
    B.space = lambda source, offers=None: full  # noqa: E731 (the space once, not per draw: it is what revise calls)
    try:
        drawn = {agent.revise(src, {"tried": [], "signature": ""}, {"index": k})["revision"] for k in range(200)}
    finally:
        B.space = space
    assert any(n.startswith("+") for n in drawn) and drawn <= {e.name for e in space(src)}


def _unseen(doc, k, stopped=True, failed=False, visible=False):
    doc["records"][k].update(feedback={"stopped": stopped, **({} if failed is None else {"failed": failed})},
                             asks=[["goal_status", [k], "d"]],
                             replies=[{"reached": False, "visible": visible, "direction": "unknown"}])


@pytest.mark.parametrize("case,expected", [("done", True), ("failed", False), ("seen", False),
                                           ("moving", False), ("no failure report", False)])
def test_a_done_report_overridden_where_the_target_is_unseen_is_a_pattern(case, expected):
    """The executor said its skill is done (stopped, not failed), every goal_status reply said the
    target is not in view, and the harness held: the completion family's pattern, once enough."""
    doc = _doc(stopped=False, moving=True, evidence="x")
    _unseen(doc, 5, stopped=case != "moving", failed={"failed": True, "no failure report": None}.get(case, False),
            visible=case == "seen")
    sigs = dict(failure_signatures(doc))
    assert ("unseen_stop" in sigs) == expected
    if expected:
        assert sigs["unseen_stop"] == [5]
        assert FAMILIES_OF["unseen_stop"][0][0] == "completion"


def test_within_a_family_the_unit_written_for_the_pattern_comes_first():
    src = (REVISIONS / "initial_arm.py").read_text()
    units = [e for e in space(src, offers=("ee", "gripper", "stopped", "failed", "skill", "holding"))
             if not e.changes]
    unseen = family_hypotheses({"failure_counts": {"unseen_stop": 4}, "failure_weights": {"unseen_stop": 4.0},
                                "failure_refs": {}})
    ranked = [e for _, e in rank_structural(units, unseen)]
    assert ranked[0].name == "+completion.trust_vla_when_unseen"
    completion = [e.name for e in ranked if e.mechanism == "completion"]
    assert completion[0] == "+completion.trust_vla_when_unseen"
    assert all(set(UNITS[n].ADDRESSES) <= set(FAMILIES_OF) for n in UNITS)  # every pattern a unit names exists


def test_a_swap_gives_up_what_the_unit_it_takes_out_measured():
    src = (REVISIONS / "initial_arm.py").read_text()
    offers = ("ee", "gripper", "stopped", "failed", "skill", "holding")
    child = apply_edits(src, insert(src, "completion.trust_vla_when_unseen").edits)
    units = [e for e in space(child, offers=offers) if not e.changes]
    back = family_hypotheses({"failure_counts": {"rolled_back": 4}, "failure_weights": {"rolled_back": 4.0},
                              "failure_refs": {}})
    kept = [{"revision": "+completion.trust_vla_when_unseen", "verdict": "supported", "targeted_effect": 13}]
    score = {e.name: s for s, e in rank_structural(units, back, assessed=kept)}
    swap = "completion.trust_vla_when_unseen->completion.keep_confirmed_when_unseen"
    assert score["+completion.keep_confirmed_when_unseen"] - score[swap] == 13.0  # not -13: the swap once got its credit
