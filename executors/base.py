"""The Executor protocol, NaVILA's mid-level action vocabulary and its command mapping.

An executor is the VLA: pure JAX ``init`` / ``act`` over batched observations. Its instruction is
encoded on the host (``encode``) into fixed-size arrays so a new query never changes a shape and
never recompiles. It is called once per executor tick (0.5 s) inside the jitted segment.

Interface v2 (``Vision``, ``PolicyIO``, ``Policy``): a policy that reads rendered pixels, its
proprioception and its own prompt tokens and returns action chunks; ``executors.chunked`` runs it
as an Executor (chunks executed entry by entry, replanning every n entries, as openpi does).

Mid-level actions (NaVILA): stop, move forward 25/50/75 cm, turn left/right 15/30/45 degrees.
Command mapping (NaVILA-Bench): forward at 0.5 m/s for cm/50 s, turn at pi/6 rad/s for deg/30 s, so
every action lasts a whole number of 0.5 s ticks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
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
    """What the executor is given at one control step. seg/depth: [B, H, W] (the low-resolution
    ray-cast: privileged, what a perfect detector would label); proprio: the arm's joint positions
    [B, n] (manipulation; for navigation None, or with ``vision`` the body's velocities [B, 3]);
    fresh: a scalar bool, whether seg/depth are a new frame (False: the frame the executor was
    given at the step before, which it need not look at again); None: treat every frame as new;
    images: only for an executor with ``vision`` (interface v2), its cameras' lit RGB this tick,
    {observation key: uint8 [B, H, W, 3]}."""

    segmentation: jnp.ndarray
    depth: jnp.ndarray
    proprio: jnp.ndarray | None = None
    fresh: jnp.ndarray | None = None
    images: dict | None = None


@struct.dataclass
class Context:
    """kappa_t as the executor sees it, per instance: [B] each."""

    refresh: jnp.ndarray  # bool: clear the visual buffer before this segment
    new_query: jnp.ndarray  # bool: the query changed at this boundary
    n_frames: jnp.ndarray  # int32: how many recent buffered frames to attend to
    # bool: the instance runs in this segment (the segments set it; None: every instance). Pads and
    # finished instances are not rendered, so a policy must not infer for them alone.
    live: jnp.ndarray | None = None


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
      argmax would hide); the segment fails those instances with "executor: non-finite output";
      ``fault_reason``: a host-side reason that replaces that text (executors.chunked);
    - ``vision`` (a ``Vision``): the render cameras it wants; the segment then passes their lit RGB
      in ``Frames.images`` each tick (and navigation's body velocities in ``Frames.proprio``);
    - ``reads_frames(state, context) -> [B] bool``: the instances whose images the next ``act``
      reads (executors.chunked: those that infer); the navigation world's C-engine segment then
      renders only those and gives the others zeros. Without it every instance is rendered.
    """

    name: str

    def encode(self, text: str) -> dict[str, np.ndarray]:
        """Host side: one instruction -> fixed-shape arrays (same keys and shapes for any text)."""

    def init(self, batch: int, seed) -> Any:
        """Initial executor state for a batch (a pytree with a leading batch axis)."""

    def act(self, state, frames: Frames, query: dict, context: Context, tick: int) -> tuple[Any, jnp.ndarray]:
        """One tick: new state and the mid-level action [B] in force for this tick."""


# ---- interface v2: what a ported pixel VLA exposes (executors.chunked runs it) -------------------


@dataclass(frozen=True)
class Vision:
    """The frames an executor asks for: observation keys of the world's render cameras ("image":
    the Go2 head camera / the Panda agent view; "wrist_image": the Panda's eye-in-hand camera), at
    width x height. An executor with ``vision = None`` (or none at all) is given no images and the
    segment renders none."""

    cameras: tuple = ("image",)
    width: int = 224
    height: int = 224


@dataclass(frozen=True)
class PolicyIO:
    """What a world's segment gives a v2 policy and takes from it (declared by the world):
    the cameras it can render, the proprioceptive ``state`` [B, state_dim] and the action chunk's
    last axis D. ``discrete``: an entry of the chunk is one score per action of a vocabulary
    (argmax picks it; navigation: executors.base.ACTIONS), held for ``durations[a]`` executor calls
    (NaVILA's mid-level actions last whole ticks); else the entry is the action itself (float,
    the arm's 7-D end-effector delta + gripper), one per call. ``stop``: the vocabulary's stop."""

    world: str
    cameras: tuple
    state_dim: int
    action_dim: int
    discrete: bool
    durations: tuple = ()
    stop: int = -1
    what: str = ""


class Policy(Protocol):
    """Interface v2, shaped like the policies a user ports (openpi's pi0 / pi0.5, Octo):

    - ``infer(obs) -> {"actions": [B, K, D] float}``, obs = {"image", "wrist_image" (where the
      world has one): uint8 [B, H, W, 3], "state": float32 [B, S], "prompt": int32 [B, L]}; pure
      JAX, traced inside the segment, so its weights live in ``self.params`` (an argument of the
      program: another checkpoint never recompiles);
    - ``tokenize(text) -> int array [L]``: its own tokenizer, on the host, one fixed L for any text
      (a new instruction is new data, never a new program);
    - optional ``image_size`` (width, height; default 224 x 224), ``cameras`` (default all the
      world renders), ``replan_every`` (chunk entries executed before the next ``infer``; default
      the whole chunk K), ``name``.

    ``executors.openpi`` takes openpi's key names ("observation/image", ..., "prompt").
    """

    def infer(self, obs: dict) -> dict:
        ...

    def tokenize(self, text: str) -> np.ndarray:
        ...


def check_head_output(name: str, out, shape: tuple, what: str, given: str) -> None:
    """At trace time (shapes are static): a learned head's output has this shape and a float dtype."""
    if tuple(out.shape) != tuple(shape) or not jnp.issubdtype(out.dtype, jnp.floating):
        raise ValueError(f"head {name!r} returned {tuple(out.shape)} {out.dtype} for {given}; "
                         f"expected {tuple(shape)} float: {what}")
