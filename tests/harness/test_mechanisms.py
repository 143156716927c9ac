"""The mechanism units (harness/mechanisms): what they name, that they compose into a revision that
runs alone, and each behaviour on scripted boundaries."""

import ast
import inspect
import re
from pathlib import Path

import numpy as np
import pytest

from adapt.edit_space import apply_edits
from adapt.structural import insert, remove, units_in
from harness.api import Frame, Observation, Task
from harness.mechanisms import FAMILIES, UNITS, core_source, unit_source

REVISIONS = Path(__file__).resolve().parents[2] / "harness" / "revisions"
MECH = Path(__file__).resolve().parents[2] / "harness" / "mechanisms"


def _forbidden_words() -> set:
    from envs_mjx.go2 import constants as G
    from envs_mjx.panda import constants as P
    from adahvla_jax.worlds import worlds
    words = set(G.CLASSES) | set(G.COLOR_NAMES) | set(G.ROOM_NAMES) | set(P.FRUIT) | set(P.BLOCK_COLORS)
    words |= set(P.CONTAINER_NAMES) | {"drawer", "cabinet"}
    words |= {s for w in worlds() for s in w.suites} | {w.name for w in worlds()}
    return {w.lower() for w in words}


def test_no_unit_names_a_suite_layout_instance_or_object():
    words = _forbidden_words()
    assert {"doorway", "red", "navila-lh", "arena-lh-l2", "apple"} <= words  # the list is the real one
    for f in sorted(MECH.glob("*.py")):
        text = f.read_text().lower()
        found = sorted(w for w in words if re.search(rf"(?<![\w-]){re.escape(w)}(?![\w-])", text))
        assert not found, f"{f.name} names {found}"
        assert not re.search(r"\b(nav|l1|l2)-\d{3}\b", text), f"{f.name} names an instance id"
    for name, cls in UNITS.items():  # and at run time: no string constant of a unit names one either
        consts = {c.value.lower() for c in ast.walk(ast.parse(unit_source(name)))
                  if isinstance(c, ast.Constant) and isinstance(c.value, str)}
        assert not any(w in c.split() for c in consts for w in words), name


def test_several_behaviours_per_family_and_units_read_only_the_harness_api():
    for fam in FAMILIES:
        assert sum(c.FAMILY == fam for c in UNITS.values()) >= 3, fam
    for name, cls in UNITS.items():
        assert name.startswith(cls.FAMILY + ".") and cls.__doc__ and isinstance(cls.PARAMS, dict)
    for f in MECH.glob("*.py"):
        mods = {n.module for n in ast.walk(ast.parse(f.read_text())) if isinstance(n, ast.ImportFrom)}
        mods |= {a.name for n in ast.walk(ast.parse(f.read_text())) if isinstance(n, ast.Import) for a in n.names}
        assert mods <= {"__future__", "dataclasses", "copy", "inspect", "pathlib", "harness.api",
                        "harness.mechanisms", "harness.mechanisms.core"}, (f.name, mods)


def _composed(names, src_name="initial_nav.py", params=None):
    src = (REVISIONS / src_name).read_text()
    for n in names:
        src = apply_edits(src, insert(src, n, (params or {}).get(n)).edits)
    return src


def test_a_composed_revision_is_one_file_that_imports_only_the_harness_api(tmp_path):
    src = _composed(["completion.trust_vla_stop", "recovery.scan_in_place"])
    mods = {n.module for n in ast.walk(ast.parse(src)) if isinstance(n, ast.ImportFrom)}
    mods |= {a.name for n in ast.walk(ast.parse(src)) if isinstance(n, ast.Import) for a in n.names}
    assert mods <= {"__future__", "dataclasses", "copy", "re", "harness.api"}, mods
    assert [u["name"] for u in units_in(src)] == ["completion.trust_vla_stop", "recovery.scan_in_place"]
    ns = {}
    exec(compile(src, str(tmp_path / "c.py"), "exec"), ns)  # runs alone: nothing but the file
    assert {"reset", "step", "_base_step", "_base_reset", "UNITS"} <= set(ns)


class Scripted:
    """A reasoner with scripted goal_status replies; plan: two goals."""

    def __init__(self, reached, visible=True, plan=2):
        self.reached, self.visible, self.n, self.asks = list(reached), visible, plan, []

    def ask(self, kind, **kw):
        self.asks.append((kind, kw))
        if kind == "plan":
            return {"goals": [{"instruction": f"go to goal {k}", "completion": "", "target": f"mark {k}"}
                              for k in range(self.n)]}
        if kind == "task_status":
            return {"complete": False, "evidence": ""}
        r = self.reached.pop(0) if self.reached else False
        return {"reached": r, "visible": self.visible, "direction": "ahead", "evidence": "same"}


def _obs(k, stopped=True, xy=(0.0, 0.0), depth=1.0):
    frame = Frame(k, float(k), np.zeros((4, 4, 3), np.uint8), np.full((8, 8), depth, np.float32),
                  np.zeros((8, 8), np.int16))
    return Observation(k, float(k), frame, {"stopped": stopped, "last_action": "stop", "actions": []},
                       {"odometry": [xy[0], xy[1], 0.0], "speed": 0.0})


def _run(src, reasoner, n, obs=_obs):
    ns = {}
    exec(compile(src, "c", "exec"), ns)
    s = ns["reset"](Task("i", "go to goal 0 then goal 1", "s", {}), reasoner)
    out = []
    for k in range(n):
        h = ns["step"](s, obs(k), reasoner)
        s = h.state
        out.append(h)
    return out


def test_trust_vla_stop_advances_then_declares_after_n_stalled_boundaries():
    src = _composed(["completion.trust_vla_stop"], params={"completion.trust_vla_stop": {"stalled_boundaries": 3}})
    hs = _run(src, Scripted([]), 12)
    tagged = [k for k, h in enumerate(hs) if "completion.trust_vla_stop" in h.mechanisms]
    assert hs[tagged[0]].progress == "advance" and hs[tagged[0]].goal_index == 1
    assert hs[tagged[1]].stop and hs[tagged[1]].progress == "complete"
    assert tagged[1] - tagged[0] == 3  # N stalled boundaries again on the new goal
    # a moving robot is no dead end: the unit never acts
    moving = _run(src, Scripted([]), 12, obs=lambda k: _obs(k, xy=(0.3 * k, 0.0)))
    assert not any("completion.trust_vla_stop" in h.mechanisms for h in moving)


def test_a_unit_that_never_acts_leaves_every_decision_as_the_base_harness_made_it():
    base = (REVISIONS / "initial_nav.py").read_text()
    src = _composed(["context.other_camera"])  # its camera is offered by no world here: inert

    def obs(k):
        return _obs(k, stopped=k % 3 == 0, xy=(0.1 * (k // 2), 0.0), depth=1.0 + (k % 4))
    field = lambda h: (h.query, h.stop, h.refresh, h.progress, h.mode, h.goal_index, h.mechanisms)  # noqa: E731
    a = [field(h) for h in _run(base, Scripted([False, True, False, False, True] * 3), 14, obs)]
    b = [field(h) for h in _run(src, Scripted([False, True, False, False, True] * 3), 14, obs)]
    assert a == b and any(x[4] == "recover" for x in a)


def test_a_removed_unit_changes_nothing_and_logs_where_it_would_have_acted():
    src = _composed(["completion.trust_vla_stop"], params={"completion.trust_vla_stop": {"stalled_boundaries": 3}})
    gone = apply_edits(src, remove(src, units_in(src)[0]).edits)
    base = (REVISIONS / "initial_nav.py").read_text()
    field = lambda h: (h.query, h.stop, h.progress, h.goal_index)  # noqa: E731
    hs, ref = _run(gone, Scripted([]), 8), _run(base, Scripted([]), 8)
    assert [field(h) for h in hs] == [field(h) for h in ref]
    logged = [k for k, h in enumerate(hs) if "removed:completion.trust_vla_stop" in h.mechanisms]
    first = next(k for k, h in enumerate(_run(src, Scripted([]), 8)) if "completion.trust_vla_stop" in h.mechanisms)
    assert logged and logged[0] == first


def test_scan_in_place_turns_for_its_boundaries_then_resumes_with_a_fresh_buffer():
    src = _composed(["recovery.scan_in_place"], params={"recovery.scan_in_place": {
        "stalled_boundaries": 2, "scan_boundaries": 2, "max_tries": 1, "turn": "turn left"}})
    hs = _run(src, Scripted([]), 9)
    q = [h.query for h in hs]
    k = q.index("turn left")
    assert q[k:k + 2] == ["turn left", "turn left"] and q[k + 2] != "turn left" and hs[k + 2].refresh
    assert q.count("turn left") == 2  # max_tries


def test_agreement_over_k_withholds_reached_unless_other_frame_selections_agree():
    class Frames(Scripted):
        def ask(self, kind, **kw):
            self.asks.append((kind, kw))
            if kind == "goal_status":  # reached only when shown more than the latest frame
                return {"reached": len(kw["frames"]) > 1, "visible": True, "direction": "ahead", "evidence": ""}
            return super().ask(kind, **kw)
    src = _composed(["context.agreement_over_k"])
    hs = _run(src, Frames([]), 5, obs=lambda k: _obs(k, stopped=False, xy=(0.5 * k, 0)))
    assert not any(h.progress == "advance" for h in hs)
    assert any("context.agreement_over_k" in h.mechanisms for h in hs)
    base = _run((REVISIONS / "initial_nav.py").read_text(), Frames([]), 5, obs=lambda k: _obs(k, stopped=False, xy=(0.5 * k, 0)))
    assert any(h.progress == "advance" for h in base)


def test_units_for_one_world_stay_inert_without_what_they_read():
    src = _composed(["recovery.retry_after_missed_grasp"])  # reads gripper / holding: not on a mobile base
    hs = _run(src, Scripted([]), 6)
    assert not any("recovery.retry_after_missed_grasp" in h.mechanisms for h in hs)

    def arm(k):
        frame = Frame(k, float(k), np.zeros((4, 4, 3), np.uint8), np.ones((8, 8), np.float32), np.zeros((8, 8), np.int16))
        return Observation(k, float(k), frame, {"stopped": False, "failed": False, "skill": "x", "holding": False},
                           {"ee": [0.4, 0.0, 0.1], "gripper": 0.0 if k in (2, 5) else 0.04})
    src = _composed(["recovery.retry_after_missed_grasp"], "initial_arm.py")
    hs = _run(src, Scripted([]), 7, obs=arm)
    acted = [k for k, h in enumerate(hs) if "recovery.retry_after_missed_grasp" in h.mechanisms]
    assert acted == [2, 5] and hs[2].query.startswith("retry") and hs[2].refresh


def test_the_core_is_the_block_a_revision_carries():
    src = _composed(["task_plan.look_ahead"])
    assert core_source() in src and inspect.getsource(UNITS["task_plan.look_ahead"]) in src


def _arm_obs(k):
    frame = Frame(k, float(k), np.zeros((4, 4, 3), np.uint8), np.ones((8, 8), np.float32), np.zeros((8, 8), np.int16))
    return Observation(k, float(k), frame, {"stopped": False, "failed": False, "skill": "x", "holding": False},
                       {"ee": [0.4, 0.0, 0.1], "gripper": 0.04})


@pytest.mark.parametrize("visible", [False, True])
def test_keep_confirmed_when_unseen_undoes_a_rollback_only_to_a_goal_out_of_view(visible):
    # goal 0 confirmed at R_0, goal 1 at R_1; the completion check then finds goal 0 undone and rolls back
    base = _run((REVISIONS / "initial_arm.py").read_text(), Scripted([True, True, False, False], visible), 2, obs=_arm_obs)
    assert base[1].progress == "rollback" and base[1].goal_index == 0 and not base[1].stop
    src = _composed(["completion.keep_confirmed_when_unseen"], "initial_arm.py")
    hs = _run(src, Scripted([True, True, False, False], visible), 2, obs=_arm_obs)
    tagged = "completion.keep_confirmed_when_unseen" in hs[1].mechanisms
    if visible:  # the reasoner sees the goal's target and still finds it undone: the rollback stands
        assert not tagged and hs[1].progress == "rollback" and not hs[1].stop
    else:  # out of view: what was confirmed stands, and the task is declared complete
        assert tagged and hs[1].stop and hs[1].progress == "complete"
    assert (hs[0].query, hs[0].progress, hs[0].goal_index) == (base[0].query, base[0].progress, base[0].goal_index)


def _arm_stopped(failed=False):
    def obs(k):
        o = _arm_obs(k)
        return Observation(o.request_id, o.time, o.frame, {**o.executor_feedback, "stopped": True, "failed": failed},
                           o.proprioception)
    return obs


@pytest.mark.parametrize("visible,failed", [(False, False), (True, False), (False, True)])
def test_trust_vla_when_unseen_accepts_a_done_skill_only_where_the_target_cannot_be_seen(visible, failed):
    src = _composed(["completion.trust_vla_when_unseen"], "initial_arm.py")
    hs = _run(src, Scripted([], visible), 4, obs=_arm_stopped(failed))
    base = _run((REVISIONS / "initial_arm.py").read_text(), Scripted([], visible), 4, obs=_arm_stopped(failed))
    tagged = [k for k, h in enumerate(hs) if "completion.trust_vla_when_unseen" in h.mechanisms]
    if visible or failed:  # the target seen undone, or the skill failed: the base harness decides (it retries)
        assert not tagged and [(h.query, h.goal_index, h.stop) for h in hs] == [(h.query, h.goal_index, h.stop) for h in base]
        assert any(h.mode == "recover" for h in base)
    else:  # blind to the target while the VLA reports its skill done: goal 0 advanced, then the task declared
        assert tagged[:2] == [0, 1] and hs[0].progress == "advance" and hs[0].goal_index == 1 and hs[0].refresh
        assert hs[1].stop and hs[1].progress == "complete"
