"""Heads that go wrong in the ways a plugged head can, for tests/executors/test_head_faults.py."""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from executors.flax_head import FlaxHead, input_size
from executors.navila_procedural import MAX_CLAUSES, VERBS, NavilaConfig


class Head(nn.Module):
    """One Dense layer to ``out`` (per instance); NaN logits where the first clause's verb is
    ``nan_verb`` (an index into VERBS; -1: never)."""

    out: tuple = (10,)
    nan_verb: int = -1

    @nn.compact
    def __call__(self, x):
        y = nn.Dense(int(np.prod(self.out)))(x).reshape(self.out)
        if self.nan_verb >= 0:
            first_verb = x[x.shape[0] - MAX_CLAUSES * len(VERBS) + self.nan_verb]
            y = jnp.where(first_verb > 0.5, jnp.nan, y)
        return y


def params(module: Head, seed: int = 0, buffer: int = 8):
    return module.init(jax.random.PRNGKey(seed), jnp.zeros(input_size(buffer)))


def make_raising(config: NavilaConfig = NavilaConfig()):
    raise RuntimeError("the converted weights do not match this module")


def make_fixed_camera():
    """Ignores the world's keywords: built for the default 40x30 camera whatever the world's is."""
    return FlaxHead(Head(), params(Head()), name="fixed-camera-head")


def make_no_checkpoint(config: NavilaConfig = NavilaConfig(noise=0.0)):
    return FlaxHead(Head(), params(Head()), name="no-checkpoint-head", config=config)


class Raises(nn.Module):
    """A head whose apply fails while traced (a shape bug in the user's code)."""

    @nn.compact
    def __call__(self, x):
        return nn.Dense(10)(x) @ jnp.ones((3, 3))  # (10,) @ (3, 3): a TypeError inside the trace


def make_apply_raises(config: NavilaConfig = NavilaConfig(noise=0.0)):
    return FlaxHead(Raises(), {"params": {"Dense_0": {"kernel": jnp.zeros((input_size(config.buffer), 10)),
                                                      "bias": jnp.zeros(10)}}}, name="raising-head", config=config)


class Two(nn.Module):
    @nn.compact
    def __call__(self, x):
        return nn.Dense(10, name="out")(nn.relu(nn.Dense(16, name="hidden")(x)))


def make_wrong_tree(config: NavilaConfig = NavilaConfig(noise=0.0)):
    """Weights of ``Head`` (one Dense_0) loaded into ``Two`` (hidden, out): they do not fit."""
    return FlaxHead(Two(), params(Head(), buffer=config.buffer), name="wrong-tree-head", config=config)


def make_wrong_shapes(config: NavilaConfig = NavilaConfig(noise=0.0)):
    """The right names, a kernel for another buffer length (the checkpoint of a 4-frame head)."""
    return FlaxHead(Head(), params(Head(), buffer=4), name="wrong-shape-head", config=config)
