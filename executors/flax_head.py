"""Plug a JAX-ported navigation VLA head: a flax module with an orbax checkpoint, by registry name.

The head sees what the stand-in sees (the visual buffer's per-object features for the targets its
instruction names, over the frames the harness lets it attend to, plus the instruction's clause
verbs) and returns logits over NaVILA's mid-level actions; this class keeps the buffer, the
context handling (refresh, attended frames) and the action durations, so a head is only a
function of its inputs: ``module.apply(params, x)`` with ``x`` one instance's ``head_inputs``
[input_size(buffer)] -> logits [10] (the README's "Plug a head" section gives the layout).
Register yours:

    from adahvla_jax.registry import register_executor
    register_executor("my-head", "my_pkg.heads:make")     # make(**kw) -> FlaxHead(...)

See examples/tiny_head.py for a complete, tested example.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp

from executors import base as B
from executors.navila_procedural import MAX_CLAUSES, N_CODES, VERBS, NavilaConfig, NavilaProcedural
from executors.weights import check_head, restore


def head_inputs(count, bearing, near, length, n_frames, verb, code, buffer: int):
    """One instance's head input [buffer * MAX_CLAUSES * 3 + MAX_CLAUSES * len(VERBS)]."""
    valid = (jnp.arange(buffer) < jnp.minimum(length, jnp.clip(n_frames, 1, buffer)))[:, None]
    safe = jnp.clip(code, 0, N_CODES - 1)
    has = (code >= 0)[None]
    feats = jnp.stack([jnp.log1p(count[:, safe]), bearing[:, safe], near[:, safe] / 12.0], -1)
    feats = jnp.where((valid & has)[..., None], feats, 0.0)
    return jnp.concatenate([feats.reshape(-1), jax.nn.one_hot(verb, len(VERBS)).reshape(-1)])


def input_size(buffer: int) -> int:
    return buffer * MAX_CLAUSES * 3 + MAX_CLAUSES * len(VERBS)


class FlaxHead(NavilaProcedural):
    """An executor whose decisions come from ``module.apply(params, inputs) -> logits [10]``."""

    def __init__(self, module, params, name: str = "flax-head", config: NavilaConfig = NavilaConfig(noise=0.0),
                 checkpoint: str | Path | None = None):
        if not isinstance(config, NavilaConfig):
            raise TypeError(f"head {name!r}: a navigation head takes a NavilaConfig, got {type(config).__name__} "
                            "(is this a table-top suite? use executors.flax_arm_head.FlaxArmHead there)")
        super().__init__(config)
        self.module, self.params, self.name = module, params, name
        self.checkpoint = str(checkpoint) if checkpoint else None

    @classmethod
    def from_checkpoint(cls, module, checkpoint: str | Path, **kw) -> "FlaxHead":
        path = Path(checkpoint).expanduser().resolve()
        return cls(module, restore(path), checkpoint=path, **kw)

    def describe(self) -> dict:
        return {"checkpoint": self.checkpoint, "module": type(self.module).__qualname__}

    def check_load(self) -> None:
        """At load (adahvla_jax.heads): tree, one apply and output shape on a zero input."""
        check_head(self.name, self.module, self.params, jnp.zeros(input_size(self.config.buffer)),
                   (len(B.ACTIONS),), "one logit per executors.base.ACTIONS")

    def _choose(self, count, bearing, near, ahead, length, n_frames, verb, code, turn,
                door_moves, door_done, k_noise, k_pick):
        x = head_inputs(count, bearing, near, length, n_frames, verb, code, self.config.buffer)
        logits = self.module.apply(self.params, x)
        B.check_head_output(self.name, logits, (len(B.ACTIONS),), "one logit per executors.base.ACTIONS",
                     f"input [{x.shape[0]}]")
        ok = jnp.isfinite(logits).all()
        return jnp.where(ok, jnp.argmax(logits), B.STOP).astype(jnp.int32), door_moves, door_done, ok


def save_params(params, checkpoint: str | Path) -> Path:
    import orbax.checkpoint as ocp
    path = Path(checkpoint).resolve()
    ckpt = ocp.StandardCheckpointer()
    ckpt.save(path, params)
    ckpt.wait_until_finished()
    return path


__all__ = ["FlaxHead", "head_inputs", "input_size", "save_params", "B"]
