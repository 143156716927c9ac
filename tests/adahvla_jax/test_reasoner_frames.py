"""The reasoner's frames: a real VLM (a backend with ``frame_size``) gets lit 320x240 RGB from the
renderer, rendered lazily from the boundary's kept state; the offline stand-ins keep the ray-cast
views they document; evidence frames are rendered when asked."""

from __future__ import annotations

import base64
import json

import cv2
import jax
import numpy as np
import pytest

from adahvla_jax.reasoner_service import Reasoners
from harness.reasoners.base import FrameView
from tests.fake_chat_server import http_error, server  # noqa: F401 - the fixture


class Spy:
    name, privileged = "spy", False

    def __init__(self, frame_size=None):
        if frame_size is not None:
            self.frame_size = frame_size
        self.frames = []

    def answer(self, kind, payload, frames, key, truth=None):
        self.frames.append(frames)
        return {"reached": False, "visible": False, "direction": "unknown", "evidence": ""}


def _views():
    return {R: FrameView(R, 1.0 * R, np.full((3, 4, 3), R, np.uint8), np.ones((3, 4), np.float32),
                         np.zeros((3, 4), np.int16), {"odometry": [0.0, 0.0, 0.0]}) for R in range(3)}


def test_only_a_backend_that_asks_gets_rendered_frames():
    asked = []

    def render(pairs, size):
        asked.append((pairs, size))
        return [np.full((size[1], size[0], 3), 100 + R, np.uint8) for _, R in pairs]
    ask = {"goal": {"target": "red sofa"}, "frames": [0, 2]}
    offline, vlm = Spy(), Spy(frame_size=(320, 240))
    for backend in (offline, vlm):
        Reasoners(backend, [_views()], [None], ["i/r0"], {"k": 0}, render)("k", "goal_status", ask)
    assert asked == [([(0, 0), (0, 2)], (320, 240))]  # the VLM's ask only
    assert [f.rgb.shape for f in offline.frames[0]] == [(3, 4, 3)] * 2
    assert [int(f.rgb[0, 0, 0]) for f in offline.frames[0]] == [0, 2]  # the ray-cast views, untouched
    assert [f.rgb.shape for f in vlm.frames[0]] == [(240, 320, 3)] * 2
    assert [int(f.rgb[0, 0, 0]) for f in vlm.frames[0]] == [100, 102]
    assert all(f.depth.shape == (3, 4) for f in vlm.frames[0])  # only the picture changes


@pytest.fixture(scope="module")
def nav_world():
    from adahvla_jax.config import EnvConfig, EvalConfig
    from adahvla_jax.engine import make_world
    from adahvla_jax.evaluate import build_run
    run = build_run(EvalConfig(env=EnvConfig(suite="navila-lh", backend="mujoco"), split="adapt", limit=2))
    by_id = {i["id"]: i for i in run.suite["instances"]}
    world = make_world(run.suite, run.config.env, [by_id[i] for i in run.instance_ids()], run.executor)
    world.state = world.init(jax.vmap(jax.random.PRNGKey)(np.arange(2)))[0]  # the C engine's states
    yield world
    world.close()


@pytest.mark.slow
def test_a_rendered_boundary_frame_is_lit_rgb_not_the_ray_cast(nav_world):
    views = nav_world.views(0, 0.0, np.arange(2))
    (img,) = nav_world.rendered.render([(0, 0)], (320, 240))
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    ray = cv2.resize(views[0].rgb, (320, 240), interpolation=cv2.INTER_NEAREST)
    assert np.abs(img.astype(int) - ray).mean() > 10  # another picture than the flat-colour ray-cast
    # the renderer's own lit frame (shading, shadows, textures: tests/envs_mjx/test_render.py) of the
    # C engine's full state at that boundary, from the head camera at the reasoner's size
    from adahvla_jax.worlds.boundary_frames import _program
    from adahvla_jax.worlds.navigation.segment import CAMERAS
    from adahvla_jax.worlds.vision import looks
    from envs_mjx import render as R
    env = nav_world.env
    r, _ = _program(env, CAMERAS["image"](env, R.REASONER_SIZE))
    direct = R.render_host(r, looks(env, {"f": r})["f"], env.physics, nav_world.state).rgb
    assert np.abs(np.asarray(direct[0], int) - img).max() <= 1
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 8  # faces lit differently, shadows, sky gradient
    assert nav_world.rendered.render([(0, 0)], (320, 240))[0] is img  # drawn once, then cached
    (other,) = nav_world.rendered.render([(1, 0)], (320, 240))
    assert np.abs(other.astype(int) - img).mean() > 5  # another instance, another layout


def test_the_openai_reasoner_asks_for_frames_at_the_reasoners_size():
    from envs_mjx.render import REASONER_SIZE
    from harness.reasoners.openai_compat import OpenAIReasoner
    from adahvla_jax.worlds.boundary_frames import wants_rendered_frames
    vlm = OpenAIReasoner("http://127.0.0.1:9/v1", "m")
    assert wants_rendered_frames(vlm) == REASONER_SIZE and vlm.image_size == max(REASONER_SIZE)
    from harness.reasoners.perceiving import PerceivingReasoner
    from harness.reasoners.oracle import OracleReasoner
    assert wants_rendered_frames(PerceivingReasoner()) is None and wants_rendered_frames(OracleReasoner()) is None


def test_a_real_vlm_is_sent_320x240_jpegs(server, tmp_path):
    """End to end, navigation on the C engine: every image the OpenAI-compatible server receives
    is a 320x240 JPEG of the renderer (every ask is refused with a 400, which is not fatal as a 401
    is: the harness holds, the frames go out)."""
    from adahvla_jax.config import EnvConfig, EvalConfig, HarnessConfig, RolloutConfig
    from adahvla_jax.evaluate import evaluate
    server.set(http_error(400))
    cfg = EvalConfig(env=EnvConfig(suite="navila-lh", backend="mujoco"), split="adapt",
                     harness=HarnessConfig(reasoner="openai", base_url=server.url, model="fake-model"),
                     rollout=RolloutConfig(repeats=1, max_decisions=3, evidence_frames="raycast"), limit=1)
    evaluate(cfg, tmp_path, api_key="sk-test", show_progress=False)
    urls = [part["image_url"]["url"] for r in server.requests for m in r["body"]["messages"]
            if isinstance(m["content"], list) for part in m["content"] if part["type"] == "image_url"]
    assert urls
    for url in urls:
        jpeg = base64.b64decode(url.removeprefix("data:image/jpeg;base64,"))
        img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        assert img.shape == (240, 320, 3)


def test_evidence_frames_are_rendered_when_asked_and_change_no_outcome(tmp_path):
    from adahvla_jax import cli
    from adahvla_jax.evidence import read
    docs = {}
    for frames in ("raycast", "rendered"):
        out = tmp_path / frames
        assert cli.main(["--split", "adapt", "--limit", "1", "--repeats", "1", "--max-decisions", "3",
                         "--backend", "mujoco", "--evidence-frames", frames, "--out", str(out), "--no-progress"]) == 0
        (f,) = (out / "evidence").glob("*.msgpack")
        docs[frames] = read(f)
        res = json.loads((out / "results.json").read_text())
        assert res["config"]["rollout"]["evidence_frames"] == frames
    shapes = {k: [cv2.imdecode(np.frombuffer(r["frame_jpeg"], np.uint8), cv2.IMREAD_COLOR).shape
                  for r in d["records"]] for k, d in docs.items()}
    assert set(shapes["raycast"]) == {(30, 40, 3)} and set(shapes["rendered"]) == {(240, 320, 3)}
    assert docs["raycast"]["outcome"] == docs["rendered"]["outcome"] and docs["raycast"]["path"] == docs["rendered"]["path"]
    from adahvla_jax.evidence import main as sheet
    assert sheet([str(next((tmp_path / "rendered" / "evidence").glob("*.msgpack"))), "--out", str(tmp_path / "s.png")]) == 0
    assert cv2.imread(str(tmp_path / "s.png")).shape == (240, 3 * 320, 3)  # the 3 frames in a row
    strip = lambda d: [{k: v for k, v in r.items() if k != "frame_jpeg"} for r in d["records"]]  # noqa: E731
    assert strip(docs["raycast"]) == strip(docs["rendered"])


@pytest.mark.slow
def test_mjx_and_the_c_engine_render_the_same_boundary_frame():
    """Both backends keep the boundary's qpos and draw it with the same tracer (MJX: the layout's
    fields in a scratch model; the C engine: the instance's own model)."""
    from adahvla_jax.config import EnvConfig, EvalConfig
    from adahvla_jax.engine import make_world
    from adahvla_jax.evaluate import build_run
    imgs = {}
    for backend in ("mujoco", "mjx"):
        run = build_run(EvalConfig(env=EnvConfig(suite="navila-lh", backend=backend), split="adapt", limit=2))
        by_id = {i["id"]: i for i in run.suite["instances"]}
        world = make_world(run.suite, run.config.env, [by_id[i] for i in run.instance_ids()], run.executor)
        world.init(jax.vmap(jax.random.PRNGKey)(np.arange(2)))
        world.views(0, 0.0, np.arange(2))
        imgs[backend] = np.stack(world.rendered.render([(0, 0), (1, 0)], (160, 120))).astype(float)
        world.close()
    mse = ((imgs["mujoco"] - imgs["mjx"]) ** 2).mean()
    assert 10 * np.log10(255 ** 2 / max(mse, 1e-9)) >= 30
