"""Interface v2 as an Executor: a policy's action chunks executed entry by entry, replanning every n.

``ChunkedExecutor(policy, io)`` is what the segment calls each executor call (navigation: a 0.5 s
tick; table top: a 20 Hz control step). It asks for the policy's cameras (``vision``: the segment
renders them then), and at a replan it builds the observation (images, ``state``, the prompt
tokens), calls ``policy.infer`` for the whole batch and keeps the chunk [B, K, D]; between replans
it takes the chunk's next entry, as openpi's clients do (``replan_every`` entries, then infer
again). A new query or a refreshed context replans at once. In navigation an entry scores NaVILA's
mid-level actions and the chosen one lasts its whole number of ticks (``PolicyIO.durations``).
``infer`` is skipped (``lax.cond``) on the calls that only read the chunk, and ``reads_frames``
tells the segment which instances infer on the next call (a stopped one waits for a new query
without inferring), so the C engine's segment renders only those.

Faults stay with their instances, as the learned heads' do: a non-finite chunk sets ``fault`` on
its own instances; a policy whose output has the wrong structure, shape or dtype (or that raises
while traced) is found on the host at ``init`` (``jax.eval_shape``), its reason kept in
``fault_reason``, and every instance of the batch fails with it instead of the run crashing.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from executors.base import Context, Frames, PolicyIO, Vision

KEYS = {"image": "image", "wrist_image": "wrist_image", "state": "state", "prompt": "prompt"}


@dataclass(frozen=True)
class ChunkConfig:
    """What shapes the program besides the policy's module and weights (the program cache's key)."""

    io: PolicyIO
    vision: Vision
    replan_every: int  # 0: the whole chunk
    keys: tuple  # (v2 key, the policy's key) pairs
    policy: str  # the policy's class, "module:qualname"
    object_id: int = 0  # a policy without ``params`` closes over its weights: a program of its own
    every_tick: bool = False  # frames for every instance every call (benchmarks), not only where read


@struct.dataclass
class ChunkState:
    """Per instance ([B, ...]): the chunk, where in it, the entry running and its calls left."""

    chunk: jnp.ndarray  # [B, K, D] float32
    pos: jnp.ndarray  # [B] int32 entries taken from the chunk
    remaining: jnp.ndarray  # [B] int32 calls left of the running entry
    action: jnp.ndarray  # [B] int32 (discrete) or [B, D] float32: the running entry's action
    stopped: jnp.ndarray  # [B] bool: chose the vocabulary's stop (until a new query)
    failed: jnp.ndarray  # [B] bool: always False (a policy has no notion of failing)
    fault: jnp.ndarray  # [B] bool: its chunk was non-finite, or the policy is faulty (fault_reason)


class ChunkedExecutor:
    def __init__(self, policy, io: PolicyIO, keys: dict = KEYS, name: str | None = None, every_tick: bool = False):
        self.policy, self.io, self.world = policy, io, io.world
        self.name = name or getattr(policy, "name", None) or type(policy).__name__
        w, h = getattr(policy, "image_size", (224, 224))
        cameras = tuple(getattr(policy, "cameras", io.cameras))
        unknown = [c for c in cameras if c not in io.cameras]
        if unknown:
            raise ValueError(f"policy {self.name!r} asks for cameras {unknown}; the {io.world} world renders "
                             f"{list(io.cameras)}")
        self.vision = Vision(cameras, int(w), int(h))
        n = int(getattr(policy, "replan_every", 0) or 0)
        if n < 0:
            raise ValueError(f"policy {self.name!r}: replan_every={n}; give a positive count of chunk entries")
        cls = type(policy)
        self.config = ChunkConfig(io, self.vision, n, tuple(keys.items()), f"{cls.__module__}:{cls.__qualname__}",
                                  0 if hasattr(policy, "params") else id(policy), bool(every_tick))
        self.module = getattr(policy, "module", None)
        self.fault_reason: str | None = None  # for every instance: the policy's output is unusable
        self._horizon = None
        self._tokens = None

    @property
    def _static_fault(self) -> str | None:
        """The reason the policy is unusable for every instance (trace-time), not a call's error."""
        return self.fault_reason

    # ---- weights: the segment passes them as an argument (adahvla_jax.worlds.executor_io.bound) -
    @property
    def params(self):
        return getattr(self.policy, "params", None)

    @params.setter
    def params(self, value):
        import copy
        self.policy = copy.copy(self.policy)
        self.policy.params = value

    def describe(self) -> dict:
        return {"policy": self.config.policy, "vision": list(self.vision.cameras),
                "image_size": [self.vision.width, self.vision.height], "replan_every": self.config.replan_every,
                "horizon": self._horizon}

    # ---- host side ----------------------------------------------------------------------------
    def encode(self, text: str) -> dict[str, np.ndarray]:
        tokens = np.asarray(self.policy.tokenize(text))
        if tokens.ndim != 1 or not np.issubdtype(tokens.dtype, np.integer):
            raise ValueError(f"policy {self.name!r}: tokenize returned {tokens.shape} {tokens.dtype}; expected "
                             "one row of integer token ids [L]")
        if self._tokens is None:
            self._tokens = len(tokens)
        if len(tokens) != self._tokens:
            raise ValueError(f"policy {self.name!r}: tokenize gave {len(tokens)} tokens for {text!r}, "
                             f"{self._tokens} before; pad or cut to one fixed length (a new length is a new program)")
        return {"tokens": tokens.astype(np.int32)}

    def init(self, batch: int, seed) -> ChunkState:
        """The first state: no chunk yet (the first call plans). Checks the policy's output here."""
        k, d = self._check(batch)
        io = self.io
        action = jnp.zeros((batch,), jnp.int32) if io.discrete else jnp.zeros((batch, io.action_dim), jnp.float32)
        z = lambda dt: jnp.zeros((batch,), dt)  # noqa: E731
        return ChunkState(chunk=jnp.zeros((batch, k, d), jnp.float32), pos=jnp.full((batch,), 1 << 30, jnp.int32),
                          remaining=z(jnp.int32), action=action, stopped=z(bool), failed=z(bool),
                          fault=jnp.full((batch,), self._static_fault is not None))

    def observation_spec(self, batch: int) -> dict:
        v, io = self.vision, self.io
        spec = {c: jax.ShapeDtypeStruct((batch, v.height, v.width, 3), jnp.uint8) for c in v.cameras}
        spec["state"] = jax.ShapeDtypeStruct((batch, io.state_dim), jnp.float32)
        spec["prompt"] = jax.ShapeDtypeStruct((batch, len(self.encode("")["tokens"])), jnp.int32)
        return spec

    def _check(self, batch: int) -> tuple[int, int]:
        """(K, D) of the policy's chunk; on a faulty policy, sets fault_reason and returns (1, D)."""
        d = self.io.action_dim
        try:
            out = jax.eval_shape(self._infer, self.observation_spec(batch))
        except Exception as e:  # noqa: BLE001 - a user's policy may raise anything: its instances fail with it
            self.fault_reason = f"policy {self.name!r} raised {type(e).__name__} on its observation: {e}"[:400]
            return 1, d
        self.fault_reason = self._problem(out, batch)
        if self.fault_reason:
            return 1, d
        self._horizon = int(out.shape[1])
        return self._horizon, d

    def _problem(self, out, batch: int) -> str | None:
        d = self.io.action_dim
        shape = tuple(getattr(out, "shape", ()))
        if len(shape) != 3 or shape[0] != batch or shape[2] != d or shape[1] < 1 or \
                not jnp.issubdtype(out.dtype, jnp.floating):
            return (f"policy {self.name!r} returned actions {shape} {getattr(out, 'dtype', type(out).__name__)} for a "
                    f"batch of {batch}; expected ({batch}, K, {d}) float: {self.io.what}")
        n = self.config.replan_every
        if n > shape[1]:
            return f"policy {self.name!r}: replan_every={n} is longer than its chunk of {shape[1]}"
        return None

    # ---- the traced part ----------------------------------------------------------------------
    def _new_chunk(self, frames: Frames, query: dict, replan, shape):
        """The policy's chunks [B, K, D] for the batch (only rows where ``replan`` are kept)."""
        obs = {c: frames.images[c] for c in self.vision.cameras}
        obs["state"] = jnp.asarray(frames.proprio, jnp.float32)
        obs["prompt"] = query["tokens"]
        return jnp.asarray(self._infer(obs), jnp.float32)

    def _infer(self, obs: dict):
        keys = dict(self.config.keys)
        out = self.policy.infer({keys[k]: v for k, v in obs.items()})
        if not isinstance(out, dict) or "actions" not in out:
            raise TypeError(f"infer returned {type(out).__name__}, not a dict with 'actions'")
        return out["actions"]

    def _plan(self, state: ChunkState, context: Context):
        """(still stopped, a new entry this call, infer this call), each [B]."""
        new = context.new_query | context.refresh
        stopped = state.stopped & ~new
        start = (state.remaining <= 0) | new
        n = self.config.replan_every or state.chunk.shape[1]
        replan = start & ((state.pos >= n) | new) & ~stopped
        if context.live is not None:  # pads and finished instances never make the policy infer
            replan = replan & context.live
        return stopped, start, replan

    def reads_frames(self, state: ChunkState, context: Context):
        """[B] bool: the instances whose images the next ``act`` reads (those that infer); the
        segment may leave the others' images unrendered. All of them with ``every_tick``."""
        replan = self._plan(state, context)[2]
        if self.config.every_tick:
            return jnp.ones_like(replan)
        return replan if self._static_fault is None else jnp.zeros_like(replan)

    def act(self, state: ChunkState, frames: Frames, query: dict, context: Context, tick=0):
        io, batch = self.io, state.pos.shape[0]
        stopped, start, replan = self._plan(state, context)
        k = state.chunk.shape[1]
        if self._static_fault is None:
            chunk = jax.lax.cond(replan.any(), lambda: jnp.where(replan[:, None, None], self._new_chunk(
                frames, query, replan, state.chunk.shape), state.chunk), lambda: state.chunk)
        else:
            chunk = state.chunk
        bad = replan & ~jnp.isfinite(chunk).reshape(batch, -1).all(-1)
        pos = jnp.where(replan, 0, state.pos)
        entry = chunk[jnp.arange(batch), jnp.minimum(pos, k - 1)]  # [B, D]
        if io.discrete:
            chosen = jnp.argmax(jnp.where(jnp.isfinite(entry), entry, -jnp.inf), -1).astype(jnp.int32)
            chosen = jnp.where(stopped, io.stop, chosen)
            hold = jnp.asarray(np.asarray(io.durations or (1,) * io.action_dim, np.int32))[chosen]
            action = jnp.where(start, chosen, jnp.where(stopped, io.stop, state.action))
            stopped = stopped | (start & (chosen == io.stop))
        else:
            hold = jnp.ones((batch,), jnp.int32)
            action = jnp.where(start[:, None], entry, state.action)
        state = state.replace(chunk=chunk, pos=jnp.where(start, pos + 1, pos),
                              remaining=jnp.where(start, hold, state.remaining) - 1, action=action,
                              stopped=stopped, fault=state.fault | bad)
        return state, action
