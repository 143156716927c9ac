"""Plug a JAX-ported table-top VLA head: a flax module with an orbax checkpoint, by registry name.

The arm's counterpart of executors.flax_head. The program around the head is arena-procedural's
(instruction reading, perception from the agent-view frames, skill sequencing, phase changes, the
failure rules of its level); the head produces every 7-D action while a skill runs:
``module.apply(params, x)`` with ``x`` one instance's skill features [skills.N_FEATURES] -> the
action [7] (end-effector position delta in m, rotation delta in rad, gripper +1 open / -1 close;
executors.arm clips it to its limits). The README's "Plug a head" section gives the layout.

    register_executor("my-arm-head", "my_pkg.heads:make_arm")   # make_arm(**kw) -> FlaxArmHead(...)
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp

from executors import base as B
from executors.arena_procedural import LEVELS, ArenaConfig, ArenaProcedural
from executors.skills import N_FEATURES
from executors.weights import check_head, restore

ACTION_SIZE = 7


class FlaxArmHead(ArenaProcedural):
    """An executor whose running skills' actions come from ``module.apply(params, feats) -> [7]``."""

    def __init__(self, module, params, name: str = "flax-arm-head", config: ArenaConfig | None = None,
                 checkpoint: str | Path | None = None):
        config = config or LEVELS["high"]
        if not isinstance(config, ArenaConfig):
            raise TypeError(f"head {name!r}: a table-top head takes an ArenaConfig, got {type(config).__name__} "
                            "(is this a navigation suite? use executors.flax_head.FlaxHead there)")
        super().__init__(config)
        self.module, self.params, self.name = module, params, name
        self.checkpoint = str(checkpoint) if checkpoint else None

    @classmethod
    def from_checkpoint(cls, module, checkpoint: str | Path, **kw) -> "FlaxArmHead":
        path = Path(checkpoint).expanduser().resolve()
        return cls(module, restore(path), checkpoint=path, **kw)

    def describe(self) -> dict:
        return {"checkpoint": self.checkpoint, "module": type(self.module).__qualname__}

    def check_load(self) -> None:
        """At load (adahvla_jax.heads): tree, one apply and output shape on a zero input."""
        own = type(self).head is not FlaxArmHead.head  # a subclass wrapping the module its own way
        check_head(self.name, self.module, self.params, jnp.zeros(N_FEATURES), (ACTION_SIZE,),
                   "the 7-D action (dx, dy, dz, drx, dry, drz, gripper) per instance",
                   apply=(lambda x: self.head(x[None])[0]) if own else None)

    def head(self, feats):
        """Actions [B, 7] of the batch's features [B, F]: the module applied to each instance."""
        return jax.vmap(lambda x: self.module.apply(self.params, x))(feats)

    def motor(self, feats, action):
        out = self.head(feats)
        B.check_head_output(self.name, out, (feats.shape[0], ACTION_SIZE),
                            "the 7-D action (dx, dy, dz, drx, dry, drz, gripper) per instance",
                            f"a batch of skill features {tuple(feats.shape)} (N_FEATURES = {N_FEATURES})")
        return out
