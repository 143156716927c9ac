"""A learned head's weights: restored from an orbax checkpoint with a clear error, and identified
by a digest of the arrays themselves (what ran, whatever folder or format they came from)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import jax
import numpy as np


def params_digest(params) -> str:
    """sha256 over every leaf's tree path, dtype, shape and bytes."""
    h = hashlib.sha256()
    for path, leaf in jax.tree_util.tree_flatten_with_path(params)[0]:
        a = np.asarray(leaf)
        h.update(f"{jax.tree_util.keystr(path)}|{a.dtype}|{a.shape}|".encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def restore(checkpoint: str | Path):
    """The params pytree of an orbax checkpoint folder; FileNotFoundError naming the path."""
    import orbax.checkpoint as ocp
    path = Path(checkpoint).expanduser().resolve()
    if not path.exists():
        raise FileNotFoundError(f"no orbax checkpoint at {path}")
    try:
        return ocp.StandardCheckpointer().restore(path)
    except Exception as e:  # noqa: BLE001 - orbax raises many kinds; the user needs the path
        raise ValueError(f"{path} is not a readable orbax checkpoint: {type(e).__name__}: {e}") from e


def _leaves(tree) -> dict:
    return {jax.tree_util.keystr(p): (tuple(np.shape(x)), np.dtype(getattr(x, "dtype", np.float32)).name)
            for p, x in jax.tree_util.tree_flatten_with_path(tree)[0]}


def _first_line(e: Exception) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0] if text else ''}"[:300]


def check_head(name: str, module, params, dummy, expect: tuple, what: str, apply=None) -> None:
    """Before any segment: ``module`` initialised on ``dummy`` (the declared input shape) has the
    tree of ``params`` (same leaves, same shapes), and one ``module.apply(params, dummy)`` runs and
    gives ``expect``. Any failure is one ValueError line naming the head; what would otherwise be
    a flax ScopeParamNotFoundError or a traceback from inside the first segment's trace.
    ``apply(dummy)``: an executor's own head function where it wraps the module (its params then
    laid out its own way, so the tree is not compared)."""
    given = f"input {tuple(np.shape(dummy))}"
    if apply is not None:
        return _check_apply(name, apply, dummy, expect, what, given)
    try:
        fresh = jax.eval_shape(module.init, jax.random.PRNGKey(0), dummy)
    except Exception as e:  # noqa: BLE001 - a user's module may raise anything
        raise ValueError(f"head {name!r}: its module fails on {given} (init): {_first_line(e)}") from None
    want, have = _leaves(fresh), _leaves(params)
    missing = sorted(set(want) - set(have))
    extra = sorted(set(have) - set(want))
    shapes = sorted(k for k in set(want) & set(have) if want[k][0] != have[k][0])
    if missing or extra or shapes:
        parts = []
        if missing:
            parts.append(f"missing {', '.join(missing[:3])}{' ...' if len(missing) > 3 else ''}")
        if extra:
            parts.append(f"unexpected {', '.join(extra[:3])}{' ...' if len(extra) > 3 else ''}")
        if shapes:
            parts.append("; ".join(f"{k} is {have[k][0]}, the module wants {want[k][0]}" for k in shapes[:3]))
        raise ValueError(f"head {name!r}: the checkpoint's tree does not fit {type(module).__name__}: "
                         f"{'; '.join(parts)} (convert the weights for this module, or load the module they are for)")
    _check_apply(name, lambda x: module.apply(params, x), dummy, expect, what, given)


def _check_apply(name, apply, dummy, expect, what, given) -> None:
    try:
        jax.eval_shape(apply, dummy)  # traces apply as the segment will
        out = apply(dummy)  # and runs it once
    except Exception as e:  # noqa: BLE001
        raise ValueError(f"head {name!r}: its module fails on {given} (apply): {_first_line(e)}") from None
    shape = tuple(np.shape(out))
    if shape != tuple(expect) or not np.issubdtype(np.asarray(out).dtype, np.floating):
        raise ValueError(f"head {name!r} returned {shape} {getattr(out, 'dtype', type(out).__name__)} for {given}; "
                         f"expected {tuple(expect)} float: {what}")
