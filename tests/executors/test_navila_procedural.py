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
def vla():  # p_ordered=0: limits 2 and 3 on every instance
    return NavilaProcedural(NavilaConfig(width=W, height=H, noise=0.0, p_ordered=0.0))


@pytest.fixture(scope="module")
def strong():  # p_ordered=1: every instance follows its clauses in order
    return NavilaProcedural(NavilaConfig(width=W, height=H, noise=0.0, p_ordered=1.0))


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


@pytest.mark.slow
def test_ordered_follows_clauses_in_order_and_moves_on_at_intermediate_targets(strong):
    f = frame((SOFA, 0, 3, 6.0), (PLANT, 34, 37, 2.5))
    text = "walk to the red sofa, then stop by the green plant"
    acts, s = run(strong, [f], text)
    assert acts[0].startswith("turn left") and int(s.clause[0]) == 0  # the first clause's sofa
    # near the sofa (intermediate): no stop, on to the plant (on the right)
    acts, s = run(strong, [frame((SOFA, 15, 25, 0.5), (PLANT, 34, 37, 2.5))], text)
    assert acts[0].startswith("turn right") and int(s.clause[0]) == 1 and not bool(s.stopped[0])
    # near the plant before the sofa: not its clause yet, it goes on toward the sofa
    acts, _ = run(strong, [frame((SOFA, 0, 3, 6.0), (PLANT, 19, 21, 0.5))], text)
    assert acts[0].startswith("turn left")
    # the last clause's target stops it
    acts, s = run(strong, [frame((SOFA, 15, 25, 0.5)), frame((PLANT, 15, 25, 0.5))], text)
    assert acts[1] == "stop" and bool(s.stopped[0])
    # through an intermediate doorway it goes on instead of stopping for good
    acts, s = run(strong, [frame((DOOR, 16, 24, 0.7)), frame(), frame(), frame()],
                  "go through the blue doorway, then turn right and walk to the red sofa")
    assert acts[:2] == ["forward 75cm", "forward 75cm"] and acts[2] == "turn right 45deg"
    assert not bool(s.stopped[0]) and int(s.clause[0]) == 1
    # a new query starts again from its first clause
    q = {k: v[None] for k, v in strong.encode(text).items()}
    s2, _ = jax.jit(strong.act)(s, frame(), q, ctx(new=True))
    assert int(s2.clause[0]) == 0


def test_ordered_is_drawn_per_instance_with_probability_p_ordered():
    keys = jax.random.split(jax.random.PRNGKey(3), 2000)
    for p in (0.0, 0.3, 1.0):
        ordered = np.asarray(NavilaProcedural(NavilaConfig(width=W, height=H, p_ordered=p)).init(2000, keys).ordered)
        assert abs(ordered.mean() - p) < 0.035, (p, ordered.mean())
    # the same key draws the same instance; p=0 leaves the per-tick stream as it was
    a = NavilaProcedural(NavilaConfig(width=W, height=H, p_ordered=0.5)).init(4, keys[:4])
    b = NavilaProcedural(NavilaConfig(width=W, height=H, p_ordered=0.5)).init(4, keys[:4])
    assert (np.asarray(a.ordered) == np.asarray(b.ordered)).all()
    assert (np.asarray(a.key) == np.asarray(keys[:4])).all()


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
