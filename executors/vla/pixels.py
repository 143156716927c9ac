"""``navila-tiny-pixels`` and ``arena-tiny-pixels``: small learned VLAs that read pixels and words.

A learned model (flax), not a stand-in: its input is what a real VLA gets through interface v2
(executors.base.Policy) and nothing else: the rendered RGB of the world's cameras, the
proprioceptive state and the instruction's tokens. No segmentation, no depth, no poses, no goal
positions. Its output is an action chunk [B, K, D], run by executors.chunked with replanning.

- **Tokenizer**: words (lower case, letters only) hashed into VOCAB ids, cut or padded to
  TOKENS; on the host, one length for any text (a new instruction is data, never a new program).
- **Network** (``PixelVLA``): the tokens through an embedding with positions and one
  self-attention layer, pooled into a text vector; each camera through four strided convolutions
  over RGB plus two coordinate planes, the text vector scaling and shifting (FiLM) the feature maps
  of the last three, flattened; the state through a Dense layer; an MLP over the three gives the
  chunk.
- **Navigation** (Go2 head camera, 64 x 64): a chunk of one entry, 10 scores over NaVILA's
  mid-level actions (``executors.base.ACTIONS``), as NaVILA emits one action per query.
- **Table top** (agent view and wrist camera, 64 x 64 each): a chunk of 5 control steps of the
  7-D end-effector delta + gripper (in units of their limits inside the network), one chunk per
  tick's frame.

Trained by behaviour cloning plus DAgger on the procedural experts' rollouts rendered in RGB
(``python -m executors.vla.train --world nav|arm``, executors.vla.pixel_train); the shipped
checkpoints are ``params/navila_tiny_pixels`` and ``params/arena_tiny_pixels`` with their
``meta.json`` (data, rounds, curves, the training machine) and ``curve.png``. Small and trained
on a stand-in's demonstrations: it imitates the procedural experts, their limits included, with its
own errors on top; docs/executors.md has its measured success beside the stand-ins'.
"""

from __future__ import annotations

import re
import zlib
from dataclasses import dataclass, replace
from pathlib import Path

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from executors import arm
from executors.base import ACTIONS

VOCAB, TOKENS = 1024, 40
PARAMS = Path(__file__).resolve().parent / "params"
ARM_SCALE = np.array([arm.MAX_POS_DELTA] * 3 + [arm.MAX_ROT_DELTA] * 3 + [1.0], np.float32)


@dataclass(frozen=True)
class Spec:
    """What a world's pixel VLA reads and writes (the shapes its checkpoint was trained for)."""

    world: str
    name: str
    cameras: tuple
    size: tuple  # (width, height) of every camera
    state_dim: int
    horizon: int  # K
    action_dim: int  # D
    replan_every: int
    checkpoint: str  # folder under params/
    channels: int = 32  # of the first convolution (the others: 2x, 2x, 4x)

    @property
    def discrete(self) -> bool:
        return self.world == "navigation"


SPECS = {"navigation": Spec("navigation", "navila-tiny-pixels", ("image",), (64, 64), 3, 1, len(ACTIONS), 1,
                            "navila_tiny_pixels"),
         "tabletop": Spec("tabletop", "arena-tiny-pixels", ("image", "wrist_image"), (64, 64), 9, 5, 7, 5,
                          "arena_tiny_pixels")}


def tokenize(text: str) -> np.ndarray:
    """TOKENS int32 word ids (0 = padding) of a text: each word hashed into 1..VOCAB-1."""
    ids = [zlib.crc32(w.encode()) % (VOCAB - 1) + 1 for w in re.findall(r"[a-z]+", text.lower())][:TOKENS]
    return np.array(ids + [0] * (TOKENS - len(ids)), np.int32)


class FiLM(nn.Module):
    @nn.compact
    def __call__(self, x, text):
        gb = nn.Dense(2 * x.shape[-1], kernel_init=nn.initializers.zeros)(text)
        g, b = jnp.split(gb, 2, -1)
        return x * (1 + g[:, None, None]) + b[:, None, None]


class PixelVLA(nn.Module):
    horizon: int
    action_dim: int
    width: int = 32  # channels of the first convolution

    @nn.compact
    def __call__(self, images: list, state, prompt):
        mask = prompt > 0
        t = nn.Embed(VOCAB, 64)(prompt) + self.param("positions", nn.initializers.normal(0.02), (TOKENS, 64))
        t = t + nn.MultiHeadDotProductAttention(num_heads=4, qkv_features=64)(nn.LayerNorm()(t), mask=mask[:, None, None, :])
        text = nn.relu(nn.Dense(128)((t * mask[..., None]).sum(1) / jnp.maximum(mask.sum(1, keepdims=True), 1)))
        seen = []
        for k, im in enumerate(images):
            x = im.astype(jnp.float32) / 255.0 - 0.5
            b, h, w, _ = x.shape
            yy, xx = jnp.meshgrid(jnp.linspace(-1, 1, h), jnp.linspace(-1, 1, w), indexing="ij")
            x = jnp.concatenate([x, jnp.broadcast_to(jnp.stack([yy, xx], -1), (b, h, w, 2))], -1)
            for i, (c, kern) in enumerate(((self.width, 5), (2 * self.width, 3), (2 * self.width, 3),
                                           (4 * self.width, 3))):
                x = nn.Conv(c, (kern, kern), strides=2, name=f"cam{k}_conv{i}")(x)
                if i:
                    x = FiLM(name=f"cam{k}_film{i}")(x, text)
                x = nn.relu(x)
            seen.append(nn.relu(nn.Dense(256, name=f"cam{k}_out")(x.reshape(b, -1))))
        s = nn.relu(nn.Dense(64)(nn.LayerNorm()(state)))
        h = nn.relu(nn.Dense(512)(jnp.concatenate([*seen, text, s], -1)))
        h = nn.relu(nn.Dense(256)(h))
        return nn.Dense(self.horizon * self.action_dim)(h).reshape(-1, self.horizon, self.action_dim)


class PixelPolicy:
    """openpi's shape (executors.openpi): ``infer(obs) -> {"actions": [B, K, D]}`` over
    ``observation/image`` (+ ``observation/wrist_image``), ``observation/state`` and ``prompt``;
    ``tokenize`` on the host; the weights in ``params``."""

    def __init__(self, spec: Spec, params=None, meta: dict | None = None, seed: int = 0, image_size=None):
        self.spec, self.meta = spec, meta or {}
        self.name = spec.name if not self.meta.get("digest") else f"{spec.name}@{self.meta['digest'][:12]}"
        # the cameras' size (N or (width, height)); frames of another size than the network's are
        # resized to it in infer
        self.image_size = (image_size,) * 2 if isinstance(image_size, int) else tuple(image_size or spec.size)
        if len(self.image_size) != 2 or min(self.image_size) < 8:
            raise ValueError(f"{spec.name}: image_size {image_size!r}; give (width, height), each at least 8 pixels")
        self.cameras, self.replan_every = spec.cameras, spec.replan_every
        self.module = PixelVLA(spec.horizon, spec.action_dim, spec.channels)
        self.params = self.init_params(seed) if params is None else params

    def init_params(self, seed: int = 0):
        w, h = self.spec.size
        images = [jnp.zeros((1, h, w, 3), jnp.uint8)] * len(self.spec.cameras)
        return self.module.init(jax.random.PRNGKey(seed), images, jnp.zeros((1, self.spec.state_dim)),
                                jnp.zeros((1, TOKENS), jnp.int32))

    def tokenize(self, text: str) -> np.ndarray:
        return tokenize(text)

    def raw(self, params, images: list, state, prompt):
        """The network's output: scores (navigation) or actions in units of their limits."""
        return self.module.apply(params, images, state, prompt)

    def infer(self, obs: dict) -> dict:
        images = [self._fit(obs[f"observation/{c}"]) for c in self.spec.cameras]
        out = self.raw(self.params, images, obs["observation/state"], obs["prompt"])
        if not self.spec.discrete:
            out = out * jnp.asarray(ARM_SCALE)
        return {"actions": out}

    def _fit(self, image):
        """A camera frame at the network's input size (area-weighted linear resize), as a real VLA's
        preprocessing resizes its cameras' frames to its own resolution."""
        w, h = self.spec.size
        if image.shape[1:3] == (h, w):
            return image
        x = jax.image.resize(image.astype(jnp.float32), (image.shape[0], h, w, image.shape[3]), "linear",
                             antialias=True)
        return jnp.clip(jnp.round(x), 0, 255).astype(jnp.uint8)

    def describe(self) -> dict:
        return {"checkpoint": self.meta.get("path"), "checkpoint_digest": self.meta.get("digest"),
                "input_size": list(self.spec.size), "image_size": list(self.image_size)}


def restore(path: Path | str, spec: Spec, image_size=None) -> PixelPolicy:
    """The policy of an orbax checkpoint folder (``checkpoint/`` and ``meta.json`` in ``path``)."""
    import json

    import orbax.checkpoint as ocp

    from executors.vla.head import checkpoint_digest
    path = Path(path).resolve()
    if not (path / "checkpoint").exists() or not (path / "meta.json").exists():
        raise FileNotFoundError(f"no {spec.name} checkpoint at {path} (expected {path}/checkpoint and meta.json); "
                                f"train one with `python -m executors.vla.train --world "
                                f"{'nav' if spec.discrete else 'arm'}`")
    meta = json.loads((path / "meta.json").read_text())
    shapes = meta.get("spec", {})
    if (shapes.get("horizon"), shapes.get("action_dim"), tuple(shapes.get("cameras", ()))) != \
            (spec.horizon, spec.action_dim, spec.cameras):
        raise ValueError(f"checkpoint {path} was trained for {shapes or 'unknown shapes'}, not {spec.name}'s "
                         f"(horizon {spec.horizon}, action_dim {spec.action_dim}, cameras {list(spec.cameras)})")
    spec = replace(spec, size=tuple(shapes["size"]), channels=shapes.get("channels", spec.channels))  # as trained
    params = ocp.StandardCheckpointer().restore(path / "checkpoint")
    meta = {**meta, "path": str(path), "digest": checkpoint_digest(path / "checkpoint")}
    return PixelPolicy(spec, jax.tree_util.tree_map(jnp.asarray, params), meta, image_size=image_size)


def navila(checkpoint: str | Path | None = None, image_size: int | None = None) -> PixelPolicy:
    """The registry's factory (``navila-tiny-pixels``): the shipped checkpoint unless one is given."""
    spec = SPECS["navigation"]
    return restore(checkpoint or PARAMS / spec.checkpoint, spec, image_size)


def arena(checkpoint: str | Path | None = None, image_size: int | None = None) -> PixelPolicy:
    """The registry's factory (``arena-tiny-pixels``): the shipped checkpoint unless one is given."""
    spec = SPECS["tabletop"]
    return restore(checkpoint or PARAMS / spec.checkpoint, spec, image_size)
