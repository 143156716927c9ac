"""The tiny VLA head's network: an MLP from skill features to the 7-D action (flax)."""

from __future__ import annotations

import flax.linen as nn
import jax.numpy as jnp

from executors import arm

# Actions are learned in units of their limits: position / MAX_POS_DELTA, rotation / MAX_ROT_DELTA.
ACTION_SCALE = jnp.array([arm.MAX_POS_DELTA] * 3 + [arm.MAX_ROT_DELTA] * 3 + [1.0])


class TinyVLA(nn.Module):
    hidden: tuple = (256, 256)

    @nn.compact
    def __call__(self, x):
        for h in self.hidden:
            x = nn.swish(nn.Dense(h)(x))
        return nn.Dense(7)(x)


def apply(module: TinyVLA, params: dict, feats):
    """Action [B, 7] of features [B, F]; params = {"net": flax params, "mean": [F], "std": [F]}."""
    x = (feats - params["mean"]) / params["std"]
    return module.apply({"params": params["net"]}, x) * ACTION_SCALE
