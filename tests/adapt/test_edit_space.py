"""The generated revision space, its ranking from evidence, and the intervals."""

import ast
import hashlib
from pathlib import Path

import numpy as np
import pytest

from adapt.edit_space import apply_edits, space
from adapt.ranking import hypotheses, rank
from adahvla_jax.stats import paired_difference, per_instance, rows, wilson

REVISIONS = Path(__file__).resolve().parents[2] / "harness" / "revisions"
INITIAL = ("initial_nav.py", "initial_arm.py")


@pytest.mark.parametrize("name", INITIAL)
def test_at_least_50_distinct_edits_that_apply_and_compile(name):
    src = (REVISIONS / name).read_text()
    edits = space(src)
    assert len({e.name for e in edits}) == len(edits), "edit names must be unique"
    digests = set()
    for e in edits:
        assert e.edits and e.tag and e.mechanism and e.predicted_effect
        child = apply_edits(src, e.edits)  # raises unless every old text occurs exactly once, in turn
        compile(child, name, "exec")
        assert e.tag in child, f"{e.name}: nothing logs its tag"
        digests.add(hashlib.sha256(child.encode()).hexdigest())
    assert len(digests) == len(edits) >= 50
    # neutral and harmful directions are in the space, not only the helpful ones
    dirs = {d for e in edits for _, d in e.direction}
    assert {"more", "less"} <= dirs
    assert sum("+" in e.name for e in edits) > 0 and any(e.name.endswith("=False") for e in edits)


def test_the_space_does_not_reference_the_catalogue():
    text = (REVISIONS.parents[1] / "adapt" / "edit_space.py").read_text()
    imported = {n.module for n in ast.walk(ast.parse(text)) if isinstance(n, ast.ImportFrom)}
    imported |= {a.name for n in ast.walk(ast.parse(text)) if isinstance(n, ast.Import) for a in n.names}
    assert not any("catalogue" in m for m in imported) and "catalogue" not in text.split('"""', 2)[2]


def test_a_descendant_leaves_edited_parameters_alone():
    src = (REVISIONS / "initial_nav.py").read_text()
    e = next(x for x in space(src) if x.name == "confirm_boundaries=2")
    child = apply_edits(src, e.edits)
    assert "(was 1)" in child
    names = {x.name for x in space(child)}
    assert not any(n.startswith("confirm_boundaries=") or "+confirm_boundaries=" in n for n in names)
    assert "lost_boundaries=4" in names
    # and a pair still applies on top of the edited child
    for x in space(child)[:80]:
        compile(apply_edits(child, x.edits), "c", "exec")


def test_the_probe_logs_exactly_where_the_parent_would_have_decided_otherwise():
    from harness.api import Frame, Observation, Task
    src = (REVISIONS / "initial_nav.py").read_text()
    e = next(x for x in space(src) if x.name == "confirm_boundaries=2")
    ns = {}
    exec(compile(apply_edits(src, e.edits), "child", "exec"), ns)

    class R:
        def __init__(self):
            self.reached = iter([False, True, True])

        def ask(self, kind, **kw):
            if kind == "plan":
                return {"goals": [{"instruction": "a", "completion": "", "target": "red"},
                                  {"instruction": "b", "completion": "", "target": "blue"}]}
            return {"reached": next(self.reached), "visible": True, "direction": "ahead", "evidence": ""}
    r = R()
    s = ns["reset"](Task("i", "walk to a then b", {}), r)
    logged = []
    for k in range(3):
        obs = Observation(k, float(k), Frame(k, float(k), None, None, None), {"stopped": False},
                          {"odometry": [0.0, 0.0, 0.0]})
        h = ns["step"](s, obs, r)
        logged.append((e.tag in h.mechanisms, h.progress))
    # boundary 1: one "reached" -- the parent (confirm 1) would have advanced; boundary 2 advances
    assert logged == [(False, "hold"), (True, "hold"), (False, "advance")]


def _obs(counts):
    rollouts = [{"rollout": f"x/{k}", "signature": sig, "events": []}
                for sig, n in counts.items() for k in range(n)]
    return {"signature": max(counts, key=counts.get), "signature_counts": counts,
            "refs": {s: [{"rollout": "x/0", "request_ids": [3]}] for s in counts}, "rollouts": rollouts}


def test_ranking_puts_edits_of_the_implicated_mechanism_first_with_the_hypothesis_direction():
    src = (REVISIONS / "initial_nav.py").read_text()
    edits = space(src)
    hyps = hypotheses(_obs({"lost_after_advance": 5, "generic": 1}))
    assert hyps[0]["mechanism"] == "progress" and hyps[0]["direction"] == "less"
    ranked = rank(edits, hyps)
    top = [e for _, e in ranked[:3]]
    assert all(e.direction == (("progress", "less"),) for e in top), [e.name for e in top]
    assert top[0].name == "confirm_boundaries=2"  # the smallest step first
    # the opposite direction ranks at the bottom, and tried edits are never proposed again
    worst = {e.name for _, e in ranked[-10:]}
    assert any(n.startswith("recover=False") or n.startswith("task_plan=False") for n in worst) or \
        ranked[-1][0] < 0
    assert "confirm_boundaries=2" not in {e.name for _, e in rank(edits, hyps, tried={"confirm_boundaries=2"})}


def test_ranking_follows_the_evidence_not_a_fixed_order():
    src = (REVISIONS / "initial_nav.py").read_text()
    edits = space(src)
    thrash = rank(edits, hypotheses(_obs({"recover_thrash": 4})))
    assert thrash[0][1].mechanism == "recovery" and thrash[0][1].direction[0][1] == "less"
    early = rank(edits, hypotheses(_obs({"premature_completion": 4})))
    assert early[0][1].name != thrash[0][1].name


def test_paired_difference_known_cases():
    a = {f"i{k}": {(0, 0): float(k % 2)} for k in range(40)}
    same = paired_difference(a, dict(a))
    assert same["diff"] == 0 and same["low"] == 0 and same["high"] == 0 and not same["excludes_zero"]
    gain = {k: {(0, 0): 1.0} for k in a}  # 20 more successes out of 40
    g = paired_difference(a, gain)
    assert g["diff"] == pytest.approx(0.5) and g["low"] > 0.3 and g["excludes_zero"]
    assert paired_difference(a, gain) == g  # a fixed seed: the same interval every time
    loss = paired_difference(gain, a)
    assert loss["high"] < 0 and loss["excludes_zero"]
    noisy = {k: ({(0, 0): 1.0} if k in ("i0", "i2") else v) for k, v in a.items()}  # one instance better
    assert not paired_difference(a, noisy)["excludes_zero"]
    with pytest.raises(ValueError, match="share no scored instance"):
        paired_difference({"x": {(0, 0): 1.0}}, {"y": {(0, 0): 1.0}})


def test_per_instance_averages_draws_and_counts_failures_as_misses():
    outs = [{"instance_id": "a", "repeat": 0, "metrics": {"success": True}},
            {"instance_id": "a", "repeat": 1, "metrics": {"success": False}},
            {"instance_id": "b", "repeat": 0, "metrics": {}, "status": "failed"}]
    assert per_instance(rows(outs)) == {"a": 0.5, "b": 0.0}


def test_wilson_interval():
    lo, hi = wilson(20, 40)
    assert lo < 0.5 < hi and hi - lo == pytest.approx(0.2953, abs=1e-3)
    assert wilson(0, 10)[0] == 0 and 0 < wilson(0, 10)[1] < 0.35
    assert wilson(10, 10)[1] == pytest.approx(1) and np.isclose(sum(wilson(3, 10)) / 2, (3 + 1.92) / (10 + 3.84), atol=1e-3)
    with pytest.raises(ValueError):
        wilson(0, 0)


def test_a_measured_loss_refutes_its_direction_for_the_next_proposal():
    from adapt.edit_space import parameters
    from adapt.ranking import lessons
    src = (REVISIONS / "initial_nav.py").read_text()
    edits, hyps = space(src), hypotheses(_obs({"lost_after_advance": 12}))
    first = rank(edits, hyps)[0][1]
    assert first.direction == (("progress", "less"),)
    child = next(e for e in edits if e.name == first.name)
    record = {"change": [list(e) for e in child.edits], "verdict": "falsified", "targeted_effect": -20}
    learned = lessons([record], parameters(src))
    assert learned == {("progress", "less"): -20.0}
    after = rank(edits, hyps, tried={first.name}, learned=learned)
    assert ("progress", "less") not in after[0][1].direction  # not a larger step of the refuted direction
    assert all(s < 0 for s, e in after if e.direction == (("progress", "less"),))
    # a small loss refutes it too: the hypothesis was put to the test on the rollouts it claimed
    small = lessons([{**record, "targeted_effect": 0}], parameters(src))
    assert ("progress", "less") not in rank(edits, hyps, tried={first.name}, learned=small)[0][1].direction


def test_a_behaviour_is_swapped_for_each_alternative_the_harness_lists():
    from adapt.edit_space import parameters
    from adapt.ranking import lessons
    src = (REVISIONS / "initial_nav.py").read_text()
    edits = {e.name: e for e in space(src)}
    swap = edits["recover_query='explore'"]
    assert swap.direction == (("recovery", "alternative"),) and "resume_query='skill'" in edits
    assert not any(n.startswith("recover_query='look_for'") for n in edits)  # never its own value
    # a thrash points first to less recovery; once that lost rollouts, to another kind of correction
    hyps = hypotheses(_obs({"recover_thrash": 6}))
    first = rank(list(edits.values()), hyps)[0][1]
    assert first.direction == (("recovery", "less"),)
    record = {"change": [list(e) for e in first.edits], "verdict": "falsified", "targeted_effect": -5}
    learned = lessons([record], parameters(src))
    after = [e for _, e in rank(list(edits.values()), hyps, tried={first.name}, learned=learned)[:3]]
    assert any(e.direction == (("recovery", "alternative"),) for e in after), [e.name for e in after]
    # one swapped behaviour failing refutes no other
    swapped = lessons([{"change": [list(x) for x in swap.edits], "verdict": "falsified", "targeted_effect": -3}],
                      parameters(src))
    assert swapped == {("recovery", "alternative"): -3.0}
    later = rank(list(edits.values()), hyps, tried={swap.name}, learned=swapped)
    assert next(s for s, e in later if e.name == "resume_query='skill'") > 0


def test_the_resumed_query_drops_only_a_leading_turn():
    from harness.api import Frame, Observation, Task
    src = (REVISIONS / "initial_nav.py").read_text()
    ns = {}
    exec(compile(apply_edits(src, {e.name: e for e in space(src)}["resume_query='skill'"].edits), "c", "exec"), ns)

    class R:
        def __init__(self):
            self.answers = iter([(False, False), (False, True)])  # not in view (stopped short), then seen

        def ask(self, kind, **kw):
            if kind == "plan":
                return {"goals": [{"instruction": "turn around and walk to the red sofa", "completion": "",
                                   "target": "red sofa"}]}
            reached, visible = next(self.answers)
            return {"reached": reached, "visible": visible, "direction": "unknown", "evidence": ""}
    r = R()
    s = ns["reset"](Task("i", "turn around and walk to the red sofa", {}), r)
    queries = []
    for k in range(2):
        obs = Observation(k, float(k), Frame(k, float(k), None, None, None), {"stopped": True},
                          {"odometry": [0.0, 0.0, 0.0]})
        queries.append(ns["step"](s, obs, r).query)
    assert queries == ["turn right and look for the red sofa", "walk to the red sofa"]
