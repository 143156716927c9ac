"""``arena-tiny-vla``: the learned tiny VLA head, plugged through the executor registry.

It is the worked example of plugging a JAX VLA head with an orbax checkpoint: the program around
it (instruction reading, perception, skill sequencing and phase changes) is arena-procedural's
at the "high" level, and the learned network (executors.vla.model) produces every action while a
skill runs. Trained by behaviour cloning on the procedural executor's own actions
(``python -m executors.vla.train``); the shipped checkpoint is ``params/tiny_vla``. A learned
model, but small and trained on a stand-in's demonstrations: it imitates the scripted motions,
with their limits, and adds its own imitation error; it does not read pixels or language itself.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import jax
import jax.numpy as jnp

from executors.arena_procedural import LEVELS, ArenaConfig
from executors.flax_arm_head import FlaxArmHead
from executors.vla.model import TinyVLA, apply

SHIPPED = Path(__file__).resolve().parent / "params" / "tiny_vla"


def checkpoint_digest(path: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(p for p in Path(path).rglob("*") if p.is_file()):
        h.update(f.relative_to(path).as_posix().encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def restore(path: Path | str) -> tuple[dict, dict]:
    """(params, meta) from an orbax checkpoint folder and its ``meta.json`` beside it."""
    import orbax.checkpoint as ocp
    path = Path(path).resolve()
    if not (path / "checkpoint").exists():
        raise FileNotFoundError(f"no tiny-VLA checkpoint at {path} (expected {path}/checkpoint and meta.json); "
                                "train one with `python -m executors.vla.train`")
    meta = json.loads((path / "meta.json").read_text())
    params = ocp.StandardCheckpointer().restore(path / "checkpoint")
    return jax.tree_util.tree_map(jnp.asarray, params), meta


class TinyVLAExecutor(FlaxArmHead):
    def __init__(self, params: dict, meta: dict, config: ArenaConfig | None = None,
                 checkpoint: str | Path | None = None):
        super().__init__(TinyVLA(tuple(meta["hidden"])), params, f"arena-tiny-vla@{meta['digest'][:12]}",
                         config or LEVELS["high"], checkpoint)
        self.meta = meta

    def head(self, feats):
        return apply(self.module, self.params, feats)

    def describe(self) -> dict:
        return {**super().describe(), "checkpoint_digest": self.meta["digest"]}


def load(checkpoint: str | Path = SHIPPED, config: ArenaConfig | None = None) -> TinyVLAExecutor:
    """The registry's factory (``arena-tiny-vla``): the shipped checkpoint unless one is given, and
    the world's executor ``config`` (its camera)."""
    params, meta = restore(checkpoint)
    meta = {**meta, "digest": checkpoint_digest(Path(checkpoint) / "checkpoint")}
    return TinyVLAExecutor(params, meta, config, Path(checkpoint).resolve())
