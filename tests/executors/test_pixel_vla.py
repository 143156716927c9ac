"""The pixel VLAs (executors.vla.pixels) and how their training data is collected (executors.vla.teacher,
executors.vla.pixel_train): the policy reads only RGB, state and tokens; the teacher records what the
student is shown and the expert's labels inside the real segment, and the expert or the student drives
as the host says."""

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from adahvla_jax.config import EnvConfig
from adahvla_jax.worlds import get_world, load_suite, with_camera
from executors.base import ACTIONS
from executors.vla import pixel_train, pixels


def test_tokenizer_has_one_length_and_ignores_case_and_punctuation():
    a, b = pixels.tokenize("Walk to the RED sofa."), pixels.tokenize("walk to the red sofa")
    assert a.shape == (pixels.TOKENS,) and a.dtype == np.int32 and (a == b).all()
    assert (a[:5] > 0).all() and (a[5:] == 0).all()
    assert not (pixels.tokenize("walk to the blue sofa") == a).all()
    assert pixels.tokenize(" ".join(["go"] * 100)).shape == (pixels.TOKENS,)


@pytest.mark.slow
@pytest.mark.parametrize("world", ["navigation", "tabletop"])
def test_policy_reads_pixels_state_and_tokens_only(world):
    spec = replace(pixels.SPECS[world], size=(32, 32))
    policy = pixels.PixelPolicy(spec)
    B = 3
    obs = {f"observation/{c}": jnp.asarray(np.random.default_rng(k).integers(0, 255, (B, 32, 32, 3)), jnp.uint8)
           for k, c in enumerate(spec.cameras)}
    obs["observation/state"] = jnp.zeros((B, spec.state_dim))
    obs["prompt"] = jnp.asarray(np.stack([policy.tokenize("pick up the apple")] * B))
    out = policy.infer(obs)["actions"]
    assert out.shape == (B, spec.horizon, spec.action_dim) and jnp.isfinite(out).all()
    # another picture gives another output: the images are read
    obs2 = {**obs, f"observation/{spec.cameras[0]}": 255 - obs[f"observation/{spec.cameras[0]}"]}
    assert not jnp.allclose(policy.infer(obs2)["actions"], out)


@pytest.mark.slow
def test_frames_of_another_size_are_resized_to_the_trained_input():
    """--image-size: the cameras render at N x N and the policy resizes to what it was trained at;
    frames at the trained size pass unchanged, a uniform frame stays that colour."""
    spec = replace(pixels.SPECS["navigation"], size=(32, 32))
    small, big = pixels.PixelPolicy(spec, seed=1), pixels.PixelPolicy(spec, seed=1, image_size=(96, 96))
    assert big.image_size == (96, 96) and small.image_size == (32, 32)
    state, prompt = jnp.zeros((2, 3)), jnp.asarray(np.stack([pixels.tokenize("go to the door")] * 2))
    flat = lambda n: jnp.full((2, n, n, 3), 77, jnp.uint8)  # noqa: E731
    assert (big._fit(flat(96)) == 77).all() and big._fit(flat(96)).shape == (2, 32, 32, 3)
    np.testing.assert_allclose(big.infer({"observation/image": flat(96), "observation/state": state, "prompt": prompt})
                               ["actions"], small.infer({"observation/image": flat(32), "observation/state": state,
                                                         "prompt": prompt})["actions"], rtol=1e-5)
    rng = np.random.default_rng(0).integers(0, 255, (2, 32, 32, 3)).astype(np.uint8)
    assert (np.asarray(small._fit(jnp.asarray(rng))) == rng).all()
    with pytest.raises(ValueError, match="image_size"):
        pixels.PixelPolicy(spec, image_size=(4, 4))


def test_image_size_option_reaches_the_factory_or_fails_clearly():
    from adahvla_jax.config import EvalConfig, ExecutorConfig
    from adahvla_jax.heads import build_executor
    world = get_world("navigation")
    cfg = EvalConfig(env=EnvConfig(suite="navila-lh"), executor=ExecutorConfig("navila-tiny-pixels", image_size=96))
    ex = build_executor(cfg, world, "navila-tiny-pixels")
    assert (ex.vision.width, ex.vision.height) == (96, 96) and ex.describe()["image_size"] == [96, 96]
    cfg = EvalConfig(env=EnvConfig(suite="navila-lh"), executor=ExecutorConfig("navila-procedural", image_size=96))
    with pytest.raises(ValueError, match="--image-size given, but its factory"):
        build_executor(cfg, world, "navila-procedural")


def test_missing_checkpoint_names_the_path_and_the_command(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"python -m executors.vla.train --world nav"):
        pixels.navila(tmp_path / "nothing")


def test_checkpoint_round_trip_keeps_outputs_and_size(tmp_path):
    spec = replace(pixels.SPECS["navigation"], size=(32, 32))
    policy = pixels.PixelPolicy(spec, seed=3)
    meta = {"spec": {"size": [32, 32], "horizon": spec.horizon, "action_dim": spec.action_dim,
                     "cameras": list(spec.cameras)}, "rounds": [], "curve": [{"step": 0, "train": 1.0, "val": 1.0,
                                                                          "val_accuracy": 0.1}]}
    pixel_train.save(tmp_path / "run", jax.device_get(policy.params), meta)
    back = pixels.navila(tmp_path / "run")
    assert back.spec.size == (32, 32) and back.name.startswith("navila-tiny-pixels@")
    obs = {"observation/image": jnp.full((2, 32, 32, 3), 90, jnp.uint8), "observation/state": jnp.ones((2, 3)),
           "prompt": jnp.asarray(np.stack([pixels.tokenize("go to the door")] * 2))}
    np.testing.assert_allclose(back.infer(obs)["actions"], policy.infer(obs)["actions"], rtol=1e-6)
    wrong = {**meta, "spec": {**meta["spec"], "horizon": 4}}
    pixel_train.save(tmp_path / "bad", jax.device_get(policy.params), wrong)
    with pytest.raises(ValueError, match="horizon"):
        pixels.navila(tmp_path / "bad")


@pytest.mark.slow
def test_teacher_records_what_the_student_sees_and_the_experts_labels():
    """Two navila-lh dev instances on the C engine: the expert drives one, the student the other."""
    world = get_world("navigation")
    suite = load_suite("navila-lh")
    ids = suite["splits"]["dev"][:2]
    suite = {**suite, "instances": [i for i in suite["instances"] if i["id"] in ids]}
    pixels.SPECS["navigation"], saved = replace(pixels.SPECS["navigation"], size=(32, 32)), pixels.SPECS["navigation"]
    try:
        env = with_camera(EnvConfig(suite="navila-lh", backend="mujoco"), world)
        teacher, policy = pixel_train.build("navigation", env)
        drive = np.array([True, False])
        samples, outcomes = pixel_train.rollouts("navigation", suite, teacher, drive, env, seed=0, bar=False)
    finally:
        pixels.SPECS["navigation"] = saved
    n = len(samples["state"])
    im = samples["images"]["image"]
    assert im.shape == (n, 32, 32, 3) and im.dtype == np.uint8
    assert im.std() > 5 and len(np.unique(im.reshape(n, -1)[:, ::97], axis=0)) > 20  # real pixels that change
    assert samples["labels"].shape == (n, 1) and samples["labels"].min() >= 0 and samples["labels"].max() < len(ACTIONS)
    assert set(np.unique(samples["group"])) <= {0, 1} and samples["tokens"].shape == (n, pixels.TOKENS)
    assert (samples["tokens"] > 0).any(1).all()  # every sample has its query's words
    # the expert-driven instance reaches its goals; the untrained student's does not move like it
    assert outcomes[0].metrics["success"]
    assert outcomes[1].metrics.get("path_length", 0.0) != outcomes[0].metrics["path_length"]


def test_shipped_navila_tiny_pixels_runs_through_the_registry(tmp_path):
    """The shipped checkpoint by its registry name: real rollouts on the C engine, the digest recorded."""
    from adahvla_jax.config import EvalConfig, ExecutorConfig, RolloutConfig
    from adahvla_jax.evaluate import build_run
    cfg = EvalConfig(env=EnvConfig(suite="navila-lh"), executor=ExecutorConfig(name="navila-tiny-pixels"),
                     rollout=RolloutConfig(repeats=1, max_decisions=3, local_processes=1), split="dev", limit=2)
    run = build_run(cfg)
    assert run.executor.name.startswith("navila-tiny-pixels@") and run.executor.vision.width == 64
    res = run.score({"initial": get_world("navigation").harnesses["initial"]}, {"initial": tmp_path / "o"})["initial"]
    assert res["executor"]["spec"] == "navila-tiny-pixels" and len(res["executor"]["digest"]) == 64
    assert all(o["status"] != "failed" for o in res["per_instance"])
    assert any(o["metrics"].get("path_length", 0) > 0.2 for o in res["per_instance"])  # it walks
