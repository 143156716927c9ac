"""A complete example of plugging a JAX-ported VLA head into adahvla-jax.

    python -m examples.tiny_head --init runs/tiny_head_ckpt     # write random weights (orbax)
    python -m adahvla_jax.evaluate --executor examples.tiny_head:make --checkpoint runs/tiny_head_ckpt \
        --split adapt --limit 2

Without --checkpoint, ``make`` reads the folder from TINY_HEAD_CKPT (default runs/tiny_head_ckpt). A real head
would be your ported VLA's action head and its converted weights; the contract is the same:
``module.apply(params, inputs) -> logits over executors.base.ACTIONS``.
"""

from __future__ import annotations

import argparse
import os

import flax.linen as nn
import jax

from executors.flax_head import FlaxHead, input_size, save_params
from executors.navila_procedural import NavilaConfig


class TinyHead(nn.Module):
    hidden: int = 64

    @nn.compact
    def __call__(self, x):
        x = nn.relu(nn.Dense(self.hidden)(x))
        return nn.Dense(10)(x)


def init_params(seed: int = 0, config: NavilaConfig = NavilaConfig()):
    return TinyHead().init(jax.random.PRNGKey(seed), jax.numpy.zeros(input_size(config.buffer)))


def make(checkpoint: str | None = None, config: NavilaConfig = NavilaConfig(noise=0.0)) -> FlaxHead:
    """The evaluator passes ``checkpoint`` (--checkpoint) and ``config`` (the world's camera)."""
    ckpt = checkpoint or os.environ.get("TINY_HEAD_CKPT", "runs/tiny_head_ckpt")
    return FlaxHead.from_checkpoint(TinyHead(), ckpt, name="tiny-head", config=config)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--init", required=True, help="folder to write a random-weight orbax checkpoint to")
    print(save_params(init_params(), ap.parse_args().init))
