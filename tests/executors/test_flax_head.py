"""The worked example of plugging a JAX-ported VLA head (flax module + orbax checkpoint)."""

import jax
import numpy as np

from adahvla_jax.worlds import get_world, load_suite
from adahvla_jax import registry
from adahvla_jax.config import EnvConfig, RolloutConfig
from adahvla_jax.engine import Item, run_batch
from examples.tiny_head import TinyHead, init_params
from executors import base as B
from executors.flax_head import head_inputs, save_params
from harness.reasoners.oracle import OracleReasoner
from harness.sandbox import revision_digest


def test_registered_head_loads_its_checkpoint_and_acts_as_its_module(tmp_path):
    params = init_params(seed=1)
    ckpt = save_params(params, tmp_path / "ckpt")
    registry.register_executor("tiny-head", "examples.tiny_head:make")
    try:
        ex = registry.make_executor("tiny-head", checkpoint=str(ckpt))
    finally:
        del registry.EXECUTORS["tiny-head"]
    cfg = ex.config
    seg = np.zeros((1, cfg.height, cfg.width), np.int16)
    seg[0, 10:20, 30:36] = 16 + 16 * 1 + 0  # a red sofa on the right
    depth = np.full((1, cfg.height, cfg.width), 3.0, np.float32)
    q = {k: v[None] for k, v in ex.encode("walk to the red sofa").items()}
    ctx = B.Context(np.zeros(1, bool), np.ones(1, bool), np.full(1, 4, np.int32))
    state, action = jax.jit(ex.act)(ex.init(1, 0), B.Frames(seg, depth), q, ctx)
    # the same decision straight from the module on the same inputs (golden path)
    x = head_inputs(state.count[0], state.bearing[0], state.near[0], state.length[0], 4,
                    q["verb"][0], q["code"][0], cfg.buffer)
    expected = int(np.argmax(TinyHead().apply(params, x)))
    assert int(action[0]) == expected


def test_head_runs_in_the_engine(tmp_path):
    ckpt = save_params(init_params(seed=2), tmp_path / "ckpt")
    ex = registry.make_executor("examples.tiny_head:make", checkpoint=str(ckpt))
    suite = load_suite("navila-lh")
    path = get_world("navigation").harnesses["initial"]
    d = revision_digest(path.read_text())
    inst = suite["instances"][0]
    out = run_batch([Item("k", d, inst, 0)], suite, EnvConfig(), ex, {d: str(path)}, OracleReasoner(),
                    RolloutConfig(max_decisions=3))
    assert out[0].decisions == 3 and out[0].metrics
