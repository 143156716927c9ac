"""openpi policies as executors, with no glue: local objects and (executors.openpi_remote) servers.

Two shapes of policy object plug in (a factory returning one is wrapped by adahvla_jax.heads):

- **openpi's own convention** (``Policy.infer`` in openpi, ``BasePolicy`` in openpi-client): a
  host-side object called per example, ``infer(obs) -> {"actions": [H, D]}`` with
  ``obs = {"observation/image": uint8 [h, w, 3], "observation/wrist_image": uint8 [h, w, 3] (only
  where the world has a wrist camera), "observation/state": float32 [S], "prompt": str}``. It has
  no ``tokenize``: it tokenizes ``prompt`` itself, as openpi's transforms do. A JAX policy that
  takes a batch may also define ``infer_batch(obs)`` with every array stacked ([N, ...]) and
  ``prompt`` a list of N strings, returning ``{"actions": [N, H, D]}``; it is then called once per
  replanning step for all instances that replan. Optional attributes: ``image_size`` (width,
  height; default 224 x 224), ``replan_every`` (default the whole chunk H), ``name``.
  These run outside the jitted segment through ``jax.experimental.io_callback`` (openpi policies
  jit themselves), on the instances that replan and run only: never on pads or finished instances,
  whose frames are not rendered.
- **interface v2** (executors.base.Policy): ``tokenize`` on the host and a pure-JAX batched
  ``infer`` traced inside the segment (``prompt`` as int32 tokens [B, L]); executors.chunked.

Which keys each world provides: ``world_keys(io)`` (docs/executors.md lists them). At build, one
call on a blank observation of the world checks the policy; a policy that reads a key the world
lacks, or returns another shape, is one error line naming the keys the world gives.

A call that raises, or returns a wrong or non-finite chunk, fails only the instances of that call
(their chunk rows become NaN, the segment fails them) with the reason (``fault_reason``, read by
the engine once after each segment; ``instance_fault_reason(b)`` per instance).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from executors.base import PolicyIO
from executors.chunked import ChunkedExecutor

OPENPI_KEYS = {"image": "observation/image", "wrist_image": "observation/wrist_image",
               "state": "observation/state", "prompt": "prompt"}


def is_policy(obj) -> bool:
    """An interface-v2 / openpi-style policy object rather than an Executor."""
    return callable(getattr(obj, "infer", None)) and not callable(getattr(obj, "act", None))


def is_host_policy(obj) -> bool:
    """openpi's own convention: per-example ``infer`` on the host, ``prompt`` as a string."""
    return is_policy(obj) and not callable(getattr(obj, "tokenize", None))


def world_keys(io: PolicyIO) -> tuple:
    """The observation keys a world gives an openpi policy, in order."""
    return (*(OPENPI_KEYS[c] for c in io.cameras), "observation/state", "prompt")


def openpi_executor(policy, io: PolicyIO, name: str | None = None, every_tick: bool = False) -> ChunkedExecutor:
    """The executor running ``policy`` (openpi key names) in a world that gives ``io``
    (``every_tick``: its cameras rendered for every instance every call, executors.chunked)."""
    if is_host_policy(policy):
        return HostPolicyExecutor(policy, io, name=name, every_tick=every_tick)
    return ChunkedExecutor(policy, io, OPENPI_KEYS, name=name, every_tick=every_tick)


def _short(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0] if text else ''}"[:300]


class HostPolicyExecutor(ChunkedExecutor):
    """ChunkedExecutor whose chunks come from a host-side openpi policy (see the module doc)."""

    def __init__(self, policy, io: PolicyIO, name: str | None = None, every_tick: bool = False):
        super().__init__(policy, io, OPENPI_KEYS, name=name, every_tick=every_tick)
        # the program calls back into this object: a program of its own, whatever the policy holds
        self.config = dataclasses.replace(self.config, object_id=id(self))
        self._prompts: list[str] = [""]
        self._ids = {"": 0}
        self._call_reason: str | None = None  # an error of a call since the engine last asked
        self._reasons: dict[int, str] = {}  # per instance: its last call's error
        self._horizon = self._probe()

    # ---- host side ----------------------------------------------------------------------------
    def encode(self, text: str) -> dict[str, np.ndarray]:
        """The prompt's index in a host table: the string itself reaches ``infer``."""
        if text not in self._ids:
            self._ids[text] = len(self._prompts)
            self._prompts.append(text)
        return {"prompt_id": np.array([self._ids[text]], np.int32)}

    def observation_spec(self, batch: int) -> dict:
        raise TypeError("a host-side openpi policy is not traced")

    @property
    def params(self):
        return None  # its weights stay with the policy, on the host side of the call

    @params.setter
    def params(self, value):
        raise TypeError("a host-side openpi policy's weights are not the segment's argument")

    @property
    def _static_fault(self):
        return None  # checked at build (_probe): a failing call fails its own instances

    @property
    def fault_reason(self) -> str | None:
        """The error of the calls since the last read (the engine reads it once per segment)."""
        reason, self._call_reason = self._call_reason, None
        return reason

    @fault_reason.setter
    def fault_reason(self, value):
        self._call_reason = value

    def describe(self) -> dict:
        own = self.policy.describe() if callable(getattr(self.policy, "describe", None)) else {}
        return {**super().describe(), "convention": "openpi (host, per example)",
                "keys": list(world_keys(self.io)), **own}

    def instance_fault_reason(self, b: int) -> str | None:
        return self._reasons.get(b)

    def _check(self, batch: int) -> tuple[int, int]:
        return self._horizon, self.io.action_dim

    def blank_observation(self) -> dict:
        v, io = self.vision, self.io
        obs = {OPENPI_KEYS[c]: np.zeros((v.height, v.width, 3), np.uint8) for c in v.cameras}
        obs["observation/state"] = np.zeros((io.state_dim,), np.float32)
        obs["prompt"] = ""
        return obs

    def _probe(self) -> int:
        """One call on a blank observation of this world: the chunk's length H, or one error line."""
        keys = ", ".join(world_keys(self.io))
        try:
            out = self._call([self.blank_observation()])[0]
        except Exception as e:  # noqa: BLE001 - a user's policy may raise anything
            raise ValueError(f"policy {self.name!r} failed on a blank observation of the {self.io.world} world, "
                             f"which gives {keys} (docs/executors.md): {_short(e)}") from None
        if isinstance(out, BaseException):
            raise ValueError(f"policy {self.name!r}: {_short(out)}") from None
        problem = self._shape_problem(out)
        if problem:
            raise ValueError(f"{problem} (the {self.io.world} world gives {keys})")
        n = self.config.replan_every
        if n > out.shape[0]:
            raise ValueError(f"policy {self.name!r}: replan_every={n} is longer than its chunk of {out.shape[0]}")
        return int(out.shape[0])

    def _shape_problem(self, out) -> str | None:
        d = self.io.action_dim
        shape, dtype = tuple(np.shape(out)), np.asarray(out).dtype
        if len(shape) != 2 or shape[1] != d or shape[0] < 1 or not np.issubdtype(dtype, np.floating):
            return (f"policy {self.name!r} returned actions {shape} {dtype} for one example; expected (H, {d}) "
                    f"float: {self.io.what}")
        if self._horizon is not None and shape[0] != self._horizon:
            return f"policy {self.name!r} returned a chunk of {shape[0]} actions, {self._horizon} before"
        return None

    def _call(self, obs: list[dict]) -> list:
        """The chunks [H, D] (or an exception, per example) of a list of observations."""
        p = self.policy
        if callable(getattr(p, "infer_many", None)):  # executors.openpi_remote: errors per example
            return list(p.infer_many(obs))
        if callable(getattr(p, "infer_batch", None)):
            stacked = {k: (np.stack([o[k] for o in obs]) if k != "prompt" else [o[k] for o in obs]) for k in obs[0]}
            out = p.infer_batch(stacked)
            return list(np.asarray(out["actions"]))
        out = []
        for o in obs:  # per example, as openpi calls it: one failing example fails only its instance
            try:
                out.append(np.asarray(p.infer(o)["actions"]))
            except Exception as e:  # noqa: BLE001 - a user's policy may raise anything
                if len(obs) == 1:
                    raise
                out.append(e)
        return out

    def _host_plan(self, replan, prompt_id, state, *images):
        """io_callback target: NaN rows except where ``replan`` (filled by the policy)."""
        replan, state = np.asarray(replan), np.asarray(state)
        b_all = replan.shape[0]
        out = np.full((b_all, self._horizon, self.io.action_dim), np.nan, np.float32)
        rows = np.flatnonzero(replan)
        if not len(rows):
            return out
        cams = self.vision.cameras
        obs = [{**{OPENPI_KEYS[c]: np.asarray(images[i][b]) for i, c in enumerate(cams)},
                "observation/state": state[b].astype(np.float32), "prompt": self._prompts[int(prompt_id[b, 0])]}
               for b in rows]
        try:
            results = self._call(obs)
            if len(results) != len(rows):
                raise ValueError(f"policy {self.name!r} returned {len(results)} chunks for {len(rows)} observations")
        except Exception as e:  # noqa: BLE001 - the call's instances fail with the reason, the run goes on
            results = [e] * len(rows)
        for b, r in zip(rows, results):
            if isinstance(r, BaseException):
                reason = f"policy {self.name!r}: {_short(r)}"
            else:
                reason = self._shape_problem(r)
                if reason is None:
                    out[b] = np.asarray(r, np.float32)
                    self._reasons.pop(int(b), None)
                    if np.isfinite(out[b]).all():
                        continue
                    reason = f"non-finite output from {self.name!r}"
            self._reasons[int(b)] = reason
            self._call_reason = reason
            out[b] = np.nan
        return out

    # ---- the traced part: a host call ---------------------------------------------------------
    def _new_chunk(self, frames, query, replan, shape):
        import jax
        from jax.experimental import io_callback
        images = [frames.images[c] for c in self.vision.cameras]
        return io_callback(self._host_plan, jax.ShapeDtypeStruct(shape, np.float32), replan, query["prompt_id"],
                           frames.proprio, *images, ordered=False)
