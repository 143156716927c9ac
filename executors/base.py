"""The Executor protocol, NaVILA's mid-level action vocabulary and its command mapping.

An executor is the VLA: pure JAX ``init`` / ``act`` over batched observations. Its instruction is
encoded on the host (``encode``) into fixed-size arrays so a new query never changes a shape and
never recompiles. It is called once per executor tick (0.5 s) inside the jitted segment.

Mid-level actions (NaVILA): stop, move forward 25/50/75 cm, turn left/right 15/30/45 degrees.
Command mapping (NaVILA-Bench): forward at 0.5 m/s for cm/50 s, turn at pi/6 rad/s for deg/30 s, so
every action lasts a whole number of 0.5 s ticks.
"""

from __future__ import annotations

import math
from typing import Any, Protocol

import jax.numpy as jnp
import numpy as np
from flax import struct

ACTIONS = ("stop", "forward 25cm", "forward 50cm", "forward 75cm", "turn left 15deg",
           "turn left 30deg", "turn left 45deg", "turn right 15deg", "turn right 30deg",
           "turn right 45deg")
STOP, FWD25, FWD50, FWD75, LEFT15, LEFT30, LEFT45, RIGHT15, RIGHT30, RIGHT45 = range(10)
FORWARD_SPEED = 0.5  # m/s
TURN_RATE = math.pi / 6  # rad/s
# Duration of each action in 0.5 s ticks, and the (vx, yaw rate) command while it runs.
DURATION_TICKS = np.array([1, 1, 2, 3, 1, 2, 3, 1, 2, 3], np.int32)
COMMANDS = np.array([[0, 0]] + [[FORWARD_SPEED, 0]] * 3 + [[0, TURN_RATE]] * 3 + [[0, -TURN_RATE]] * 3,
                    np.float32)


def command(action):
    """Body-frame (vx, yaw rate) command [..., 2] of mid-level actions [...]."""
    return jnp.asarray(COMMANDS)[action]


@struct.dataclass
class Frames:
    """What the executor is given at one control step. seg/depth: [B, H, W]; proprio: the arm's
    joint positions [B, n] (manipulation; None for navigation, whose executor sees only its camera);
    fresh: a scalar bool, whether seg/depth are a new frame (False: the frame the executor was
    given at the step before, which it need not look at again); None: treat every frame as new."""

    segmentation: jnp.ndarray
    depth: jnp.ndarray
    proprio: jnp.ndarray | None = None
    fresh: jnp.ndarray | None = None


@struct.dataclass
class Context:
    """kappa_t as the executor sees it, per instance: [B] each."""

    refresh: jnp.ndarray  # bool: clear the visual buffer before this segment
    new_query: jnp.ndarray  # bool: the query changed at this boundary
    n_frames: jnp.ndarray  # int32: how many recent buffered frames to attend to


class Executor(Protocol):
    """A VLA as the rollout engine sees it.

    Optional parts (the learned heads, executors.flax_head and executors.flax_arm_head, have them):

    - ``world``: the world it is built for ("navigation", "tabletop"), checked when it is loaded;
    - ``params``: its weights, a pytree. The segment passes them as an argument of the jitted
      program, so an executor reads its weights only from ``self.params``: another checkpoint then
      never recompiles and never runs on the weights of the first. Whatever else shapes the program
      must show in ``name``, ``config`` or ``module`` (the program cache's key);
    - ``describe() -> dict``: what results.json records of it (checkpoint path, ...); the
      evaluator adds the digest of ``params``;
    - ``state.fault`` [B] bool: its own output was non-finite (a discrete head's logits, which
      argmax would hide); the segment fails those instances with "executor: non-finite output".
    """

    name: str

    def encode(self, text: str) -> dict[str, np.ndarray]:
        """Host side: one instruction -> fixed-shape arrays (same keys and shapes for any text)."""

    def init(self, batch: int, seed) -> Any:
        """Initial executor state for a batch (a pytree with a leading batch axis)."""

    def act(self, state, frames: Frames, query: dict, context: Context, tick: int) -> tuple[Any, jnp.ndarray]:
        """One tick: new state and the mid-level action [B] in force for this tick."""


def check_head_output(name: str, out, shape: tuple, what: str, given: str) -> None:
    """At trace time (shapes are static): a learned head's output has this shape and a float dtype."""
    if tuple(out.shape) != tuple(shape) or not jnp.issubdtype(out.dtype, jnp.floating):
        raise ValueError(f"head {name!r} returned {tuple(out.shape)} {out.dtype} for {given}; "
                         f"expected {tuple(shape)} float: {what}")
