"""Fork on divergence: a child follows its parent's rollout until it decides otherwise.

Before the first boundary where a child and its parent decide differently, the child's world is,
draw for draw, the parent's own rollout (adahvla_jax.attribution). When the parent is rolled out in
the same batch on the same draw -- the child's *base* (``engine.Item.base``) -- the child need not
be stepped until then. While it is *dormant* its harness is stepped on the base's observation, the
base's decision serves as its shadow's (one parent step instead of two), and the physics leaves its
row alone. It wakes at the first boundary where its handoff sends the world something else than
the base's (query, stop, refresh, frame count), where its harness or the base's fails, where both
stop, or where the base's rollout ends in a segment or at the decision limit: the base's row --
physics and executor state, boundary frame, the world's per-row bookkeeping (``PER_ROW``) -- is
copied into the child's, and the child goes on as any other rollout. A child that never acts costs
no physics; one that acts late, only what is left of its rollout. Every rollout comes out bit for
bit as the child's alone (a row's arithmetic does not depend on what shares the batch:
engine.padding), which the tests check in both worlds. A child scored in a later batch than its
parent's rollout replays that rollout's recorded rows instead (adahvla_jax.replay).

Only the C engine saves anything (MJX steps every row of the batch anyway), and only where nothing
is drawn later from a boundary's stored state (rendered evidence frames, a VLM sent rendered
frames); elsewhere a child is rolled out in full beside its shadow.
"""

from __future__ import annotations

import copy

import jax
import numpy as np

from adahvla_jax.attribution import WORLD_FIELDS


class Followers:
    """The dormant children of a batch: {child row: base row}."""

    def __init__(self, items, enabled: bool = True):
        index = {it.key: b for b, it in enumerate(items)}
        self.base: dict[int, int] = {}
        for b, it in enumerate(items):
            p = index.get(it.base) if enabled and it.base else None
            if p is None:  # no base in this batch (or following off): the child runs beside its shadow
                continue
            src = items[p]
            same = (it.shadow in (None, src.digest) and src.instance["id"] == it.instance["id"] and src.seed == it.seed
                    and src.repeat == it.repeat and src.reasoner is it.reasoner and src.options == it.options)
            if not same:
                raise ValueError(f"{it.key}: its base {it.base} is not its shadow parent (or, unshadowed, a rollout) "
                                 "on the same draw")
            if src.base:
                raise ValueError(f"{it.key}: its base {it.base} follows another rollout itself")
            self.base[b] = p

    def wakes(self, results: dict, items) -> list[tuple[int, int]]:
        """(base, child) of the dormant children that wake at this boundary (``results``: the
        harness step results by call key); they are no longer dormant."""
        out = []
        for c, p in list(self.base.items()):
            rc, rp = results[items[c].key], results[items[p].key]
            if (not rc.ok or not rp.ok or rc.handoff["stop"]
                    or any(rc.handoff[k] != rp.handoff[k] for k in WORLD_FIELDS)):
                out.append((p, c))
                del self.base[c]
        return out

    def ended(self, still_active) -> list[tuple[int, int]]:
        """(base, child) of the dormant children whose base is no longer running; no longer dormant."""
        out = [(p, c) for c, p in self.base.items() if not still_active[p]]
        for _, c in out:
            del self.base[c]
        return out

    def drop(self, rows) -> None:
        for c in rows:
            self.base.pop(c, None)

    def release(self) -> list[tuple[int, int]]:
        out = [(p, c) for c, p in self.base.items()]
        self.base.clear()
        return out


def fork_rows(world, carry, pairs: list[tuple[int, int]]):
    """Copy each (source, destination) row of the batch: the carry's leaves with a batch axis
    (numpy in place, JAX arrays functionally) and the world's per-row attributes (``PER_ROW``)."""
    if not pairs:
        return carry
    src, dst = np.array([p for p, _ in pairs]), np.array([c for _, c in pairs])
    n = len(world.instances)

    def leaf(x):
        if getattr(x, "ndim", 0) == 0 or x.shape[0] != n:
            return x
        if isinstance(x, np.ndarray):
            x = x if x.flags.writeable else x.copy()
            x[dst] = x[src]
            return x
        return _copy_rows(x, *bucket(src, dst))
    carry = jax.tree_util.tree_map(leaf, carry)
    for name in world.PER_ROW:
        rows = getattr(world, name)
        if isinstance(rows, np.ndarray):
            if not rows.flags.writeable:
                rows = rows.copy()
                setattr(world, name, rows)
            rows[dst] = rows[src]
        else:
            for p, c in pairs:
                rows[c] = copy.deepcopy(rows[p])
    return carry


@jax.jit
def _copy_rows(x, src, dst):
    return x.at[dst].set(x[src])


@jax.jit
def _set_rows(x, dst, vals):
    return x.at[dst].set(vals)


def bucket(*rows: np.ndarray) -> list[np.ndarray]:
    """Row index arrays (and row values) padded to the next power of two by repeating their last
    entry, which writes the same value to the same row again: a JAX array's rows are set by one
    jitted program per leaf shape and bucket, not a new eager one for every row count."""
    k = len(rows[0])
    pad = (1 << (k - 1).bit_length()) - k
    return [np.concatenate([r, np.repeat(r[-1:], pad, axis=0)]) if pad else r for r in rows]


def set_rows(x, dst: np.ndarray, vals: np.ndarray):
    """``x`` with rows ``dst`` set to ``vals`` (numpy in place, a JAX array functionally)."""
    if isinstance(x, np.ndarray):
        x = x if x.flags.writeable else x.copy()
        x[dst] = vals
        return x
    return _set_rows(x, *bucket(dst, vals))


def can_follow(world, env_config, rendered) -> bool:
    """Following saves physics on the C engine, in a world that names its per-row state, when no
    boundary state is kept for drawing frames later (module docstring)."""
    return (env_config.backend == "mujoco" and hasattr(world, "PER_ROW")
            and not (rendered is not None and rendered.wanted))


def with_bases(items: list, names: list, follow: dict | None = None) -> tuple[list, list]:
    """Each shadowed child's base (``Item.base``): the batch's rollout of its parent on the same
    draw, where the parent is scored in the batch anyway (a rollout added for the children alone
    costs a parent's physics, which children that act from their first boundaries never repay).
    An unshadowed item whose name ``follow`` maps to a digest ({name: digest}) gets that
    revision's rollout on its draw (a selected harness on the Initial Harness's, say). A base
    follows nothing itself. Items (and their ``names``) are reordered so that each base's
    children come right after it: a batch cut into parts (``max_batch``) keeps them together."""
    from dataclasses import replace

    def draw(it, digest):
        return digest, it.instance["id"], it.seed, it.repeat, id(it.reasoner)
    rollout_of = {draw(it, it.digest): k for k, it in enumerate(items)}
    items, is_base, group = list(items), set(), list(range(len(items)))
    for k, it in enumerate(items):
        target = it.shadow or (follow or {}).get(names[k])
        p = rollout_of.get(draw(it, target)) if target and target != it.digest else None
        if p is not None and k not in is_base and items[p].base is None:
            items[k] = replace(it, base=items[p].key)
            is_base.add(p)
            group[k] = p
    order = sorted(range(len(items)), key=lambda k: (group[k], k != group[k], k))
    return [items[k] for k in order], [names[k] for k in order]
