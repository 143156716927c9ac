"""How a segment program calls its executor: the weights as an argument, the output checked.

- The executor's ``params`` (a learned head's weights) are an argument of the jitted program, never
  a constant closed over: another checkpoint of the same head reuses the compiled program on its
  own weights. The program cache's key holds what the program does close over (class, name,
  config, module) and the weights' shapes and dtypes, never their values.
- The action is checked once at trace time (shape and dtype, with an error naming the executor)
  and per instance at every call: a non-finite (or, for a discrete vocabulary, out-of-range)
  action, or an executor state whose ``fault`` is set, marks that instance, and it is replaced by a
  harmless one (stop / zero motion) so the fault stays the executor's and does not become physics'.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec


@dataclass(frozen=True)
class ActionSpec:
    """What a world's segment takes from the executor per instance and control call."""

    shape: tuple  # per instance: () for a discrete action, (7,) for a continuous one
    n_discrete: int  # size of the discrete vocabulary (0: continuous, float)
    what: str


def executor_key(executor) -> tuple:
    params = getattr(executor, "params", None)
    leaves, tree = jax.tree_util.tree_flatten(params)
    shapes = tuple((tuple(np.shape(x)), str(jnp.result_type(x))) for x in leaves)
    module = getattr(executor, "module", None)
    return (type(executor).__module__, type(executor).__qualname__, executor.name, getattr(executor, "config", None),
            None if module is None else (type(module).__module__, repr(module)), tree, shapes)


def place_params(executor, mesh=None):
    """The executor's weights on the device(s) the segment runs on (replicated over a mesh)."""
    params = getattr(executor, "params", None)
    if params is None:
        return None
    if mesh is None:
        return jax.device_put(params, jax.local_devices()[0])
    return jax.device_put(params, NamedSharding(mesh, PartitionSpec()))


def bound(executor, params):
    """The executor reading its weights from ``params`` (traced arrays inside the program)."""
    if params is None:
        return executor
    ex = copy.copy(executor)
    ex.params = params
    return ex


def checked_act(executor, params, spec: ActionSpec, es, frames, query, ctx, t):
    """executor.act on ``params``; returns (state, safe action, fault [B] bool)."""
    es, action = bound(executor, params).act(es, frames, query, ctx, t)
    batch = frames.segmentation.shape[0]
    expect = (batch, *spec.shape)
    kind = jnp.integer if spec.n_discrete else jnp.floating
    if tuple(action.shape) != expect or not jnp.issubdtype(action.dtype, kind):
        raise ValueError(f"executor {executor.name!r} returned actions {tuple(action.shape)} {action.dtype}; "
                         f"expected {expect} {'int' if spec.n_discrete else 'float'} ({spec.what})")
    if spec.n_discrete:
        bad = (action < 0) | (action >= spec.n_discrete)
        safe = jnp.where(bad, 0, action)
    else:
        bad = ~jnp.isfinite(action).reshape(batch, -1).all(-1)
        safe = jnp.where(bad.reshape(batch, *([1] * len(spec.shape))), 0.0, action)
    fault = getattr(es, "fault", None)
    if fault is not None:
        bad = bad | fault
    return es, safe, bad
