"""An openpi-shaped policy object (images + state + prompt tokens -> action chunk), written here as a
small flax model, plugs in with one registry line and runs inside the segment on both backends and
in both worlds: it receives real rendered pixels (uint8, the right shapes, not blank, different per
scene and over time), its chunks run with replanning, a new instruction or harness revision never
recompiles, and a policy that goes wrong fails its own instances with the reason recorded.

docs/executors.md shows the policy below (between the markers); a test checks that it still does.
"""

import re
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from adahvla_jax.config import EnvConfig, EvalConfig, ExecutorConfig, RolloutConfig
from adahvla_jax.evaluate import build_run
from adahvla_jax.registry import register_executor
from adahvla_jax.worlds import get_world, programs
from adahvla_jax.worlds.navigation.segment import POLICY_IO as NAV_IO
from adahvla_jax.worlds.tabletop.segment import POLICY_IO as ARM_IO
from executors.base import ACTIONS, FWD75, LEFT15, Context, Frames
from executors.chunked import ChunkedExecutor

DOCS = Path(__file__).resolve().parents[2] / "docs" / "executors.md"

# --- docs/executors.md: the policy ---
import zlib  # noqa: E402

import flax.linen as nn  # noqa: E402


class TinyVLA(nn.Module):
    """Each camera through a strided conv, the prompt through an embedding, the state through a
    Dense layer; out comes a chunk of ``horizon`` actions of ``action_dim``."""

    horizon: int
    action_dim: int

    @nn.compact
    def __call__(self, images, state, prompt):
        seen = [nn.Conv(8, (3, 3), strides=2)(im.astype(jnp.float32) / 255.0).mean((1, 2)) for im in images]
        words = nn.Embed(64, 8)(prompt).mean(1)
        h = nn.relu(nn.Dense(32)(jnp.concatenate([*seen, words, nn.Dense(8)(state)], -1)))
        return nn.Dense(self.horizon * self.action_dim)(h).reshape(-1, self.horizon, self.action_dim)


class TinyPolicy:
    """openpi's shape: infer(obs) -> {"actions": [B, K, D]}; its own tokenizer; weights in params."""

    name = "tiny-openpi"
    image_size = (32, 32)  # width, height of every camera it asks for
    replan_every = 2  # chunk entries executed before the next infer
    horizon = 4
    WORLDS = {"navigation": (("image",), 3, 10), "tabletop": (("image", "wrist_image"), 9, 7)}

    def __init__(self, world: str, seed: int = 0):  # the evaluator passes its world's name
        self.cameras, state_dim, action_dim = self.WORLDS[world]
        self.module = TinyVLA(self.horizon, action_dim)
        w, h = self.image_size
        images = [jnp.zeros((1, h, w, 3), jnp.uint8)] * len(self.cameras)
        self.params = self.module.init(jax.random.PRNGKey(seed), images, jnp.zeros((1, state_dim)),
                                       jnp.zeros((1, 16), jnp.int32))

    def tokenize(self, text: str) -> np.ndarray:  # host side: 16 word ids, whatever the text
        ids = [zlib.crc32(w.encode()) % 63 + 1 for w in text.lower().split()][:16]
        return np.array(ids + [0] * (16 - len(ids)), np.int32)

    def infer(self, obs: dict) -> dict:
        images = [obs[f"observation/{c}"] for c in self.cameras]
        return {"actions": self.module.apply(self.params, images, obs["observation/state"], obs["prompt"])}
# --- end ---


SEEN: list = []  # what the spy's infer was given, per call: {key: numpy array}


class Spy(TinyPolicy):
    """TinyPolicy that also sends its observation to the host (jax.debug.callback) for the checks."""

    def infer(self, obs):
        jax.debug.callback(lambda o: SEEN.append({k: np.asarray(v) for k, v in o.items()}), obs)
        return super().infer(obs)


class WrongShape(TinyPolicy):
    def infer(self, obs):
        return {"actions": super().infer(obs)["actions"][..., :-1]}


class NanFor(TinyPolicy):
    """NaN actions for the instances whose prompt's token ids add up to ``total``."""

    total = -1

    def infer(self, obs):
        a = super().infer(obs)["actions"]
        return {"actions": jnp.where((obs["prompt"].sum(1) == self.total)[:, None, None], jnp.nan, a)}


register_executor("tiny-openpi", f"{__name__}:Spy")  # the one line that plugs it in
register_executor("tiny-openpi-wrong-shape", f"{__name__}:WrongShape")
register_executor("tiny-openpi-nan", f"{__name__}:NanFor")


def _config(suite, backend="mujoco", executor="tiny-openpi", split="dev", decisions=2):
    cam = (16, 12) if suite == "navila-lh" else (32, 24)
    return EvalConfig(env=EnvConfig(suite=suite, backend=backend, width=cam[0], height=cam[1]),
                      executor=ExecutorConfig(name=executor), rollout=RolloutConfig(repeats=1, max_decisions=decisions),
                      split=split, limit=2)


def _run(suite, backend, harness="initial", **kw):
    """Two instances, two decisions, one harness revision: the outcomes."""
    run = build_run(_config(suite, backend, **kw))
    res = run.score({"h": run.harness(str(harness))}, {"h": None}, show_progress=False)["h"]
    return run, res["per_instance"]


def _check_pixels(seen, cameras, state_dim, live=2):
    """Real frames: uint8 at the policy's size, a lit scene (many colours), the two instances' agent
    views / head views differ, and every camera's view changes as the robot moves. An instance that
    does not infer at a call may get a blank image there (the navigation world's C engine renders
    only what the policy reads), but every instance gets frames."""
    assert seen, "the policy was never called"
    for obs in seen:
        for c in cameras:
            img = obs[f"observation/{c}"]
            assert img.dtype == np.uint8 and img.shape[1:] == (32, 32, 3), (c, img.shape, img.dtype)
        assert obs["observation/state"].shape[1:] == (state_dim,) and obs["observation/state"].dtype == np.float32
        assert obs["prompt"].shape[1:] == (16,) and obs["prompt"].dtype == np.int32
    for i, obs in enumerate(seen):  # never an infer for pads or finished instances alone (black frames)
        assert any(obs[f"observation/{c}"][:live].max() > 0 for c in cameras), f"infer call {i}: all live frames black"
    for c in cameras:
        drawn = [[im for im in (obs[f"observation/{c}"][b] for obs in seen) if im.max() > 0] for b in range(live)]
        assert all(drawn), f"{c}: an instance never got a rendered frame"
        assert max(len(np.unique(f.reshape(-1, 3), axis=0)) for fs in drawn for f in fs) > 20, \
            f"{c}: never more than a few colours: not a rendered scene"
        assert any(len(fs) > 1 and np.abs(fs[0].astype(int) - fs[-1]).mean() > 0.5 for fs in drawn), \
            f"{c}: the view did not change"
    first = seen[0]["observation/image"]
    assert np.abs(first[0].astype(int) - first[1]).mean() > 2, "two scenes look the same"


FIRST: dict = {}  # (world, backend) -> the first frames the policy got (the instances' initial states)


def _same_first_frames(world, backend, frames):
    """Both backends give the policy the same first frames (when both ran in this session)."""
    FIRST[world, backend] = frames
    other = FIRST.get((world, "mujoco" if backend == "mjx" else "mjx"))
    if other is not None:
        mse = np.mean((frames.astype(float) - other) ** 2)
        assert mse == 0 or 10 * np.log10(255.0 ** 2 / mse) >= 30.0, f"{world}: the backends' frames differ"


def _no_recompile(suite, backend, tmp_path, world):
    """Another harness revision on other instances (new instructions): no new trace, no new program."""
    before = set(programs._PROGRAMS)
    traces = programs.TRACES["count"]
    src = get_world(world).harnesses["initial"].read_text()
    changed = tmp_path / "changed.py"
    changed.write_text(src + "\n# another revision\n")
    _, out = _run(suite, backend, harness=changed, split="test")
    assert programs.TRACES["count"] == traces, "a new harness revision or instruction recompiled"
    assert set(programs._PROGRAMS) == before
    assert all(o["status"] != "failed" for o in out), [o["reason"] for o in out]


def test_docs_show_this_policy():
    src = Path(__file__).read_text()
    mine = src.split("# --- docs/executors.md: the policy ---\n")[1].split("# --- end ---")[0]
    blocks = re.findall(r"```python\n(.*?)```", DOCS.read_text(), re.S)
    assert any(b.strip() == mine.replace("  # noqa: E402", "").strip() for b in blocks), \
        "docs/executors.md no longer shows the policy of this test"


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["mujoco", "mjx"])
def test_navigation_policy_sees_pixels_and_never_recompiles(backend, tmp_path):
    SEEN.clear()
    run, out = _run("navila-lh", backend)
    ex = run.executor
    assert isinstance(ex, ChunkedExecutor) and ex.vision.cameras == ("image",) and ex.world == "navigation"
    assert all(o["status"] == "timeout" and o["decisions"] == 2 for o in out), [o["reason"] for o in out]
    assert any(o["metrics"]["path_length"] > 0.05 for o in out)  # its actions moved the robot
    _check_pixels(SEEN, ("image",), 3)
    _same_first_frames("navigation", backend, SEEN[0]["observation/image"][:2])
    # 6 ticks; an entry lasts 1-3 ticks and 2 entries run between infers: a call every 2-6 ticks
    assert 1 <= len(SEEN) <= 6
    _no_recompile("navila-lh", backend, tmp_path, "navigation")


@pytest.mark.slow
def test_navigation_renders_only_the_frames_the_policy_reads(monkeypatch):
    """The C engine's navigation segment traces an instance's camera only at the ticks where the
    policy infers for it (ChunkedExecutor.reads_frames); the rollouts are the same as when every
    instance is rendered every tick."""
    from adahvla_jax.worlds import vision as V
    traced, render_c = [], V.render_c

    def counting(rends, fns, lks, physics, state, active):
        traced.append(int(np.sum(active)))
        return render_c(rends, fns, lks, physics, state, active)
    monkeypatch.setattr(V, "render_c", counting)
    _, some = _run("navila-lh", "mujoco", decisions=4)
    read = sum(traced)
    traced.clear()
    from executors import openpi
    monkeypatch.setattr(openpi, "openpi_executor", partial(openpi.openpi_executor, every_tick=True))
    _, every = _run("navila-lh", "mujoco", decisions=4)
    assert sum(traced) == 2 * 4 * 3, traced  # 2 instances, 4 decisions of 3 ticks
    assert 0 < read < sum(traced)
    keep = ("status", "decisions", "metrics")
    assert [{k: o[k] for k in keep} for o in some] == [{k: o[k] for k in keep} for o in every]


# The C engine only: on MJX the table top's segment compiling once and matching the C engine is
# test_arm_engine's, both cameras rendering alike test_render's, and an openpi policy on MJX that
# never recompiles is the navigation test's above (this one cost 97 s of MJX compile on a CPU).
@pytest.mark.slow
@pytest.mark.parametrize("backend", ["mujoco"])
def test_table_top_policy_sees_both_cameras_and_never_recompiles(backend, tmp_path):
    SEEN.clear()
    run, out = _run("arena-lh-l1", backend)
    assert run.executor.vision.cameras == ("image", "wrist_image")
    assert all(o["status"] == "timeout" for o in out), [o["reason"] for o in out]
    assert all(o["metrics"]["path_length"] > 0.01 for o in out)  # the end effector moved
    _check_pixels(SEEN, ("image", "wrist_image"), 9)
    first = np.stack([SEEN[0][f"observation/{c}"][:2] for c in ("image", "wrist_image")])
    _same_first_frames("tabletop", backend, first)
    assert len(SEEN) == 2 * 20 // 2  # 40 control steps, replanning every 2
    _no_recompile("arena-lh-l1", backend, tmp_path, "tabletop")


def test_wrong_action_shape_fails_its_instances_with_the_reason():
    run, out = _run("navila-lh", "mujoco", executor="tiny-openpi-wrong-shape")
    assert run.executor.fault_reason
    for o in out:
        assert o["status"] == "failed" and o["metrics"] == {}
        assert o["reason"].startswith("executor: policy 'tiny-openpi' returned actions (64, 4, 9) float32 for a "
                                      "batch of 64; expected (64, K, 10) float: one score per executors.base.ACTIONS")
        assert "R_0" in o["reason"] and "physics" not in o["reason"]


def test_non_finite_chunk_fails_only_its_own_instance():
    policy = TinyPolicy("navigation")
    run = build_run(_config("navila-lh"))
    by_id = {i["id"]: i for i in run.suite["instances"]}
    totals = [int(policy.tokenize(by_id[i]["instruction"]).sum()) for i in run.instance_ids()]
    assert totals[0] != totals[1]
    NanFor.total = totals[0]
    _, out = _run("navila-lh", "mujoco", harness="single-vla", executor="tiny-openpi-nan")
    assert out[0]["status"] == "failed" and out[0]["reason"].startswith(
        "executor: non-finite output at R_0 from 'tiny-openpi'")
    assert out[1]["status"] != "failed" and out[1]["decisions"] == 2


class _Counting:
    """A chunk whose entry k at the c-th infer is c * 10 + k (arm) or scores action ``k`` (nav)."""

    params = None

    def __init__(self, nav: bool, k: int = 4, n: int = 3):
        self.nav, self.horizon, self.replan_every, self.image_size = nav, k, n, (8, 8)

    def tokenize(self, text):
        return np.zeros(4, np.int32)

    def infer(self, obs):
        b = obs["state"].shape[0]
        if self.nav:  # entries: forward 75 cm (3 ticks), then left 15 deg (1 tick), ...
            seq = jnp.array([FWD75, LEFT15, FWD75, LEFT15])[: self.horizon]
            return {"actions": jnp.broadcast_to(jax.nn.one_hot(seq, len(ACTIONS)), (b, self.horizon, len(ACTIONS)))}
        c = obs["state"][:, :1, None]  # the caller counts its infers in the state
        return {"actions": jnp.broadcast_to(c * 10 + jnp.arange(self.horizon)[None, :, None], (b, self.horizon, 7))}


def _calls(ex, n_calls, batch=2, state_of=lambda i: i):
    es = ex.init(batch, jax.random.split(jax.random.PRNGKey(0), batch))
    ctx = Context(np.zeros(batch, bool), np.zeros(batch, bool), np.ones(batch, np.int32))
    images = {c: jnp.zeros((batch, 8, 8, 3), jnp.uint8) for c in ex.vision.cameras}
    acts = []
    step = jax.jit(ex.act)
    for i in range(n_calls):
        frames = Frames(jnp.zeros((batch, 2, 2), jnp.int16), jnp.zeros((batch, 2, 2)),
                        jnp.full((batch, ex.io.state_dim), float(state_of(i))), images=images)
        es, a = step(es, frames, {"tokens": jnp.zeros((batch, 4), jnp.int32)}, ctx)
        acts.append(np.asarray(a))
    return np.stack(acts)


def test_chunks_run_entry_by_entry_and_replan_every_n():
    arm = ChunkedExecutor(_Counting(nav=False), ARM_IO, {k: k for k in ("image", "wrist_image", "state", "prompt")})
    # the state at call i is i: an infer at call i returns entries i*10 + k; replans at calls 0, 3, 6
    got = _calls(arm, 7)[:, 0, 0]
    assert got.tolist() == [0, 1, 2, 30, 31, 32, 60]
    nav = ChunkedExecutor(_Counting(nav=True), NAV_IO, {k: k for k in ("image", "state", "prompt")})
    # each mid-level action lasts its ticks: 75 cm three, 15 degrees one; after 3 entries a new chunk
    assert _calls(nav, 9)[:, 0].tolist() == [FWD75] * 3 + [LEFT15] + [FWD75] * 3 + [FWD75] * 2


def test_an_executor_without_vision_renders_nothing():
    from adahvla_jax.worlds import load_suite
    from adahvla_jax.worlds.navigation.segment import make_segment
    from envs_mjx.go2.nav_env import BatchConfig, NavBatch
    from executors.locomotion import for_body
    from executors.navila_procedural import NavilaConfig, NavilaProcedural
    su = load_suite("navila-lh")
    env = NavBatch(BatchConfig(width=16, height=12), su["instances"][:1], {la["name"]: la for la in su["layouts"]})
    seg = make_segment(env, NavilaProcedural(NavilaConfig(width=16, height=12)), for_body("base", env.model, ""))
    assert seg._rends == {} and seg._render == {} and seg.looks == {}
    env.close()
