"""A policy written as openpi writes them (``Policy.infer(obs)`` per example: numpy in, numpy out,
the prompt a string it reads itself, a jitted network inside) runs in both worlds with no glue: it
gets exactly the keys its world has (no wrist image in navigation), real rendered frames of live
instances only, the harness's query as text; ``infer_batch`` gives the same rollouts in fewer
calls; a call that raises fails its own instances with the reason; a key the world lacks is one
line at build."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from adahvla_jax.config import EnvConfig, EvalConfig, ExecutorConfig, RolloutConfig
from adahvla_jax.evaluate import build_run
from adahvla_jax.registry import register_executor
from executors.openpi import HostPolicyExecutor

SEEN: list = []  # every observation any OpenpiStyle policy was given
BATCHES: list = []  # the sizes of infer_batch calls
FAIL_ON: dict = {"word": None}


@jax.jit
def _net(image, state, n_words):
    """Scores from the image's colour means, the state and the prompt's length: different per view."""
    colour = image.astype(jnp.float32).mean((0, 1)) / 255.0  # [3]
    base = jnp.concatenate([colour, state[:3] * 0 + jnp.tanh(state[:3]), jnp.array([n_words / 10.0])])
    w = jnp.sin(jnp.arange(base.shape[0] * 40, dtype=jnp.float32).reshape(base.shape[0], 40))
    return jnp.tanh(base @ w)  # [40]


class OpenpiStyle:
    """openpi's Policy shape: ``infer(obs) -> {"actions": [H, D]}`` for one example."""

    image_size = (32, 32)  # width, height
    replan_every = 2

    def __init__(self, world: str):
        self.dim = {"navigation": 10, "tabletop": 7}[world]

    def infer(self, obs: dict) -> dict:
        SEEN.append(obs)
        if FAIL_ON["word"] and FAIL_ON["word"] in obs["prompt"]:
            raise RuntimeError(f"cannot read {FAIL_ON['word']!r}")
        z = np.asarray(_net(obs["observation/image"], obs["observation/state"], len(obs["prompt"].split())))
        actions = z[: 4 * self.dim].reshape(4, self.dim)
        return {"actions": actions if self.dim == 10 else 0.02 * actions}


class Batched(OpenpiStyle):
    def infer_batch(self, obs: dict) -> dict:
        n = len(obs["prompt"])
        BATCHES.append(n)
        return {"actions": np.stack([self.infer({k: v[i] for k, v in obs.items()})["actions"] for i in range(n)])}


class WantsWrist(OpenpiStyle):
    def infer(self, obs):
        return super().infer({**obs, "observation/image": obs["observation/wrist_image"]})


register_executor("openpi-style", f"{__name__}:OpenpiStyle")
register_executor("openpi-style-batched", f"{__name__}:Batched")
register_executor("openpi-style-wrist", f"{__name__}:WantsWrist")


def _run(suite, executor="openpi-style", decisions=3, harness="initial"):
    cfg = EvalConfig(env=EnvConfig(suite=suite, backend="mujoco", width=32, height=24),
                     executor=ExecutorConfig(name=executor), rollout=RolloutConfig(repeats=1, max_decisions=decisions),
                     split="dev", limit=2)
    run = build_run(cfg)
    SEEN.clear()
    BATCHES.clear()
    res = run.score({"h": run.harness(harness)}, {"h": None}, show_progress=False)["h"]
    return run, res["per_instance"]


def _check(seen, keys, state_dim):
    assert seen, "never called"
    for obs in seen:
        assert set(obs) == set(keys), sorted(obs)
        assert isinstance(obs["prompt"], str) and obs["prompt"], obs["prompt"]
        assert obs["observation/state"].dtype == np.float32 and obs["observation/state"].shape == (state_dim,)
        for k in keys:
            if k.startswith("observation/") and k != "observation/state":
                im = obs[k]
                assert im.dtype == np.uint8 and im.shape == (32, 32, 3), (k, im.shape, im.dtype)
                assert len(np.unique(im.reshape(-1, 3), axis=0)) > 5, f"{k}: a blank frame reached infer"


def test_an_openpi_policy_runs_on_navigation_with_no_glue():
    run, out = _run("navila-lh")
    assert isinstance(run.executor, HostPolicyExecutor)
    assert all(o["status"] == "timeout" and o["decisions"] == 3 for o in out), [o["reason"] for o in out]
    assert any(o["metrics"]["path_length"] > 0.05 for o in out)
    _check(SEEN[1:], ("observation/image", "observation/state", "prompt"), 3)  # [0]: the build's blank probe
    assert len({o["prompt"] for o in SEEN[1:]}) >= 2  # each instance's own query


def test_infer_batch_gives_the_same_rollouts_in_fewer_calls():
    _, single = _run("navila-lh")
    calls = len(SEEN) - 1
    _, batched = _run("navila-lh", executor="openpi-style-batched")
    assert [(o["status"], o["decisions"], o["metrics"]) for o in batched] == \
        [(o["status"], o["decisions"], o["metrics"]) for o in single]
    assert sum(BATCHES) - 1 == calls and max(BATCHES) == 2 and len(BATCHES) < calls + 1


def test_a_call_that_raises_fails_its_own_instance_with_the_reason():
    run = build_run(EvalConfig(env=EnvConfig(suite="navila-lh", width=32, height=24), split="dev", limit=2))
    words = [set(i["instruction"].split()) for i in run.suite["instances"] if i["id"] in run.instance_ids()]
    FAIL_ON["word"] = sorted(words[0] - words[1])[0]
    try:
        _, out = _run("navila-lh", harness="single-vla")
    finally:
        FAIL_ON["word"] = None
    assert out[0]["status"] == "failed" and out[0]["reason"].startswith(
        f"executor: policy 'openpi-style': RuntimeError: cannot read {FAIL_ON['word']!r}"[:40]), out[0]["reason"]
    assert out[1]["status"] == "timeout" and out[1]["decisions"] == 3


def test_a_key_the_world_lacks_is_one_line_at_build():
    with pytest.raises(ValueError) as e:
        _run("navila-lh", executor="openpi-style-wrist")
    msg = str(e.value)
    assert "\n" not in msg and "KeyError: 'observation/wrist_image'" in msg
    assert "the navigation world, which gives observation/image, observation/state, prompt" in msg


@pytest.mark.slow
def test_an_openpi_policy_runs_on_the_table_top_with_both_cameras():
    _, out = _run("arena-lh-l1", decisions=1)
    assert all(o["status"] == "timeout" for o in out), [o["reason"] for o in out]
    _check(SEEN[1:], ("observation/image", "observation/wrist_image", "observation/state", "prompt"), 9)
