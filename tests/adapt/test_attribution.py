"""Attribution the revision cannot forge: a child's support comes from where the evaluator saw
its asks or decisions first differ from its parent's (stepped as a shadow on the child's own
observations), never from the tags the child logs."""

from pathlib import Path

import pytest

from adahvla_jax.attribution import families
from adahvla_jax.config import EnvConfig, EvalConfig, RolloutConfig
from adahvla_jax.evaluate import build_run
from adapt.assess import compare, verdict

PARENT = Path(__file__).resolve().parents[2] / "harness" / "revisions" / "initial_nav.py"
SRC = PARENT.read_text()
FORGED_TAG = '    refresh, stop, progress, mechanisms = False, False, "hold", []\n'
assert FORGED_TAG in SRC and "recent_frames: int = 3" in SRC and "confirm_stop: int = 2" in SRC
CHILDREN = {
    # changes what the reasoner sees (context) and logs a completion tag it does not own, from R_0 on
    "forged": SRC.replace("recent_frames: int = 3", "recent_frames: int = 0").replace(
        FORGED_TAG, FORGED_TAG + '    mechanisms.append("completion:confirm_stop")\n'),
    "same": SRC + "\n# a comment: the same behaviour\n",
}
COMPLETION = {"mechanism": "completion", "tag": "completion:confirm_stop"}


@pytest.fixture(scope="module")
def scored(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("attr")
    paths = {"parent": PARENT}
    for name, src in CHILDREN.items():
        paths[name] = tmp / f"{name}.py"
        paths[name].write_text(src)
    run = build_run(EvalConfig(env=EnvConfig(suite="fake-lh"), split="adapt", limit=6,
                               rollout=RolloutConfig(repeats=1, max_decisions=16, local_processes=1)))
    outs = {k: tmp / k for k in paths}
    res = run.score(paths, outs, show_progress=False, shadows={k: PARENT for k in CHILDREN})
    return outs, res


def test_a_forged_tag_gets_no_support(scored):
    outs, res = scored
    divs = [o["divergence"] for o in res["forged"]["per_instance"]]
    # what it really changed, from the first boundary with an earlier frame to leave out (its tag logs from R_0)
    assert all(d and d["R"] >= 1 and d["family"] == "context" and "asks" in d["diff"] for d in divs)
    assert all("completion:confirm_stop" in d["child_tags"] for d in divs)  # kept, as explanation only
    cmp = compare(outs["parent"] / "evidence", outs["forged"] / "evidence", COMPLETION)
    assert cmp["n_triggered"] == len(divs) and cmp["n_gated"] == 0 and verdict(cmp) == "untested"
    assert cmp["moved_families"] == {"context": len(divs)}
    # the same child claiming what it changed is attributed
    ctx = compare(outs["parent"] / "evidence", outs["forged"] / "evidence", {"mechanism": "context"})
    assert ctx["n_gated"] == len(divs)


def test_an_unchanged_behaviour_never_diverges_and_unshadowed_items_record_none(scored):
    outs, res = scored
    assert all(o["divergence"] == {} for o in res["same"]["per_instance"])
    assert all(o["divergence"] is None for o in res["parent"]["per_instance"])
    cmp = compare(outs["parent"] / "evidence", outs["same"] / "evidence", COMPLETION)
    assert cmp["n_triggered"] == 0 and verdict(cmp) == "untested"


def _shadowed(parent_handoff, parent_asks, later=None):
    from types import SimpleNamespace

    from adahvla_jax.attribution import Shadows
    it = SimpleNamespace(key="c/i/s0/r0", shadow="p" * 64,
                         shadow_record={0: (parent_handoff, parent_asks), **(later or {}), "end": ""})
    sh = Shadows([it])
    sh.on_reset({})
    return sh, it.key


@pytest.mark.parametrize("declares", [False, True])
def test_where_asks_and_decision_both_differ_both_families_moved(declares):
    """An extra goal_status ask is progress; if the decision at that boundary also differs (a
    declare: completion), the divergence names both, so a completion claim is gated there."""
    h = {"query": "q", "stop": False, "refresh": False, "vla_frames": 4, "goal_index": 0, "mode": "execute",
         "progress": "rollback"}
    asks = [("task_status", [3], "a")]
    sh, key = _shadowed(h, asks)
    child = {**h, "mechanisms": []}
    if declares:
        child.update(stop=True, query="", progress="complete")
    sh.compare(0, 0, child, {}, {key: asks + [("goal_status", [3], "b")]})
    moved = sh.outcome(0)["family"]
    assert families(moved) == ({"progress", "completion"} if declares else {"progress"})
    assert (0 in sh.live) != declares  # asked otherwise, decided alike: the shadow goes on


def test_a_child_that_asks_otherwise_but_decides_alike_acted_where_it_first_decides_otherwise():
    h = {"query": "q", "stop": False, "refresh": False, "vla_frames": 4, "goal_index": 0, "mode": "execute",
         "progress": "hold"}
    asks = [("goal_status", [0], "a")]
    sh, key = _shadowed(h, asks, {1: (h, asks)})
    sh.compare(0, 0, {**h, "mechanisms": []}, {}, {key: asks + [("goal_status", [0], "b")]})
    sh.compare(0, 1, {**h, "query": "", "stop": True, "progress": "complete", "mechanisms": []}, {}, {key: asks})
    div = sh.outcome(0)
    assert div["R"] == 1 and div["family"] == "completion" and 0 not in sh.live


def test_asking_a_question_again_about_other_frames_is_context():
    from adahvla_jax.attribution import ask_family
    gs = lambda *f: ("goal_status", list(f), "x")  # noqa: E731
    assert ask_family([gs(1, 2)], [gs(1, 2), gs(3)]) == "context"  # the same question, another frame selection
    assert ask_family([gs(3)], []) == "progress"  # a question left out
    assert ask_family([gs(3)], [gs(3), ("task_status", [3], "y")]) == "completion"
    assert ask_family([gs(3)], [gs(4)]) == "context"
