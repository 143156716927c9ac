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
