"""The stand-in VLA's documented limits, each checked on synthetic frames (no physics)."""

import jax
import numpy as np
import pytest

from envs_mjx.go2 import constants as C
from executors import base as B
from executors.navila_procedural import NavilaConfig, NavilaProcedural

W, H = 40, 30
SOFA = C.semantic_code("sofa", "red")
PLANT = C.semantic_code("plant", "green")
DOOR = C.semantic_code("doorway", "blue")


@pytest.fixture(scope="module")
def vla():
    return NavilaProcedural(NavilaConfig(width=W, height=H, noise=0.0))


def frame(*objects):
    """objects: (code, first column, last column, depth). Columns 0..39, left to right."""
    seg = np.full((1, H, W), C.SEG_FLOOR, np.int16)
    depth = np.full((1, H, W), 5.0, np.float32)
    for code, c0, c1, d in objects:
        seg[0, 8:20, c0:c1 + 1] = code
        depth[0, 8:20, c0:c1 + 1] = d
    return B.Frames(seg, depth)


def ctx(refresh=False, new=False, n=8):
    return B.Context(np.array([refresh]), np.array([new]), np.array([n], np.int32))


def run(vla, frames_seq, text, n=8, refresh_at=None):
    act = jax.jit(vla.act)
    q = {k: v[None] for k, v in vla.encode(text).items()}
    s = vla.init(1, 0)
    actions = []
    for t, f in enumerate(frames_seq):
        s = s.replace(remaining=s.remaining * 0)  # every frame is a decision, for the test
        s, a = act(s, f, q, ctx(refresh=(t == refresh_at), new=(t == 0), n=n))
        actions.append(B.ACTIONS[int(a[0])])
    return actions, s


def test_command_mapping_matches_navila_bench():
    assert B.DURATION_TICKS[B.FWD75] * 0.5 * B.FORWARD_SPEED == pytest.approx(0.75)
    assert B.DURATION_TICKS[B.LEFT45] * 0.5 * B.TURN_RATE == pytest.approx(np.pi / 4)
    assert np.asarray(B.command(np.array([B.RIGHT15])))[0, 1] == pytest.approx(-np.pi / 6)


def test_limit1_good_at_one_local_instruction(vla):
    acts, _ = run(vla, [frame((SOFA, 18, 22, 4.0))], "walk to the red sofa")
    assert acts == ["forward 75cm"]
    acts, _ = run(vla, [frame((SOFA, 0, 4, 3.0))], "walk to the red sofa")
    assert acts[0].startswith("turn left")  # target on the left: turn toward it
    acts, s = run(vla, [frame((SOFA, 15, 25, 0.5))], "walk to the red sofa")
    assert acts == ["stop"] and bool(s.stopped[0])


def test_limit2_multi_stage_goes_to_nearest_mentioned(vla):
    # The first clause's sofa is far on the left; the later plant is near on the right.
    f = frame((SOFA, 0, 3, 6.0), (PLANT, 34, 37, 2.5))
    acts, _ = run(vla, [f], "walk to the red sofa, then stop by the green plant")
    assert acts[0].startswith("turn right")
    acts, _ = run(vla, [f], "walk to the red sofa")
    assert acts[0].startswith("turn left")


def test_limit3_stops_when_any_told_landmark_is_near(vla):
    f = frame((SOFA, 0, 3, 6.0), (PLANT, 19, 21, 0.5))
    acts, _ = run(vla, [f], "walk to the red sofa, then stop by the green plant")
    assert acts == ["stop"]


def test_limit4_loses_a_target_that_leaves_its_view(vla):
    seen_right = frame((SOFA, 34, 38, 3.0))
    empty = frame()
    acts, _ = run(vla, [seen_right, empty], "walk to the red sofa", n=1)
    assert acts[1] == "turn left 45deg"  # searches toward its default, not where the sofa went
    acts, _ = run(vla, [seen_right, empty], "turn right and walk to the red sofa", n=1)
    assert acts[1] == "turn right 45deg"  # ...or toward the clause's hint


def test_limit5_misled_by_stale_frames_unless_refreshed(vla):
    stale = frame((SOFA, 34, 38, 3.0))  # the sofa was on the right, long ago
    empty = frame()
    acts, _ = run(vla, [stale, empty, empty], "walk to the red sofa", n=8)
    assert acts[2].startswith("turn right")  # acts on the stale frame
    acts, _ = run(vla, [stale, empty, empty], "walk to the red sofa", n=8, refresh_at=2)
    assert acts[2] == "turn left 45deg"  # refreshed buffer: an honest search
    # a stale close view makes it stop early
    acts, _ = run(vla, [frame((SOFA, 15, 25, 0.5)), empty], "walk to the red sofa")
    assert acts[0] == "stop"


def test_doorway_passage(vla):
    acts, s = run(vla, [frame((DOOR, 16, 24, 0.7)), frame(), frame()], "go through the blue doorway")
    assert acts == ["forward 75cm", "forward 75cm", "stop"]


def test_encoding_is_fixed_shape(vla):
    a = vla.encode("walk to the red sofa")
    b = vla.encode("Turn left and leave the bedroom through the blue doorway, walk to the red sofa, "
                   "go to the green plant, then stop by the white bed.")
    c = vla.encode("anything at all")
    assert {k: v.shape for k, v in a.items()} == {k: v.shape for k, v in b.items()} == {k: v.shape for k, v in c.items()}
