"""Replay a recorded rollout: a child scored in a later batch than its parent's rollout restores
the parent's row where it first decides otherwise.

Following (adahvla_jax.follow) saves a child's physics only where its parent's rollout on the
same draw shares its batch. An adaptation race scores a child after its parent, so the parent's
rollouts are recorded instead (``RolloutConfig.record_rows``): beside each rollout's evidence,
``rows/<key>.rows`` keeps its row of the batch at every boundary -- the carry's leaves (physics and
executor state, boundary frame) and the world's per-row bookkeeping (``PER_ROW``; an append-only
list as its new tail) after the reset and after each segment, with the segment's evidence and how
the rollout ended there -- and the parts of each decision that reach the world.

A child whose parent's rollout on its draw is recorded (``engine.Item.replay``) starts *replaying*:
the physics leaves its row alone; after each segment its world row is set to the parent's there,
so its boundary view and observation are the parent's, and its harness is stepped on them. At the
first boundary where its handoff sends the world something else than the parent's did (or either
failed, or it stops), the carry row recorded there is restored and the child runs from it as any
other rollout; where the parent's rollout ended in a segment, so does the child's. Rollouts do not
depend on what shares their batch (engine.padding), so a replayed child comes out bit for bit as
one rolled out in full, which the tests check in both worlds. A record is used only where its
draw is the child's and its first row equals the child's own initial row; otherwise the child is
rolled out in full.
"""

from __future__ import annotations

import os
import zlib
from pathlib import Path

import msgpack
import numpy as np

from adahvla_jax.attribution import WORLD_FIELDS
from adahvla_jax.follow import set_rows

ROWS = "rows"  # the folder beside evidence/
SUFFIX = ".rows"
_ND, _SCALAR = 1, 2  # msgpack extension codes: an array, a numpy scalar


def _default(x):
    if isinstance(x, np.ndarray):
        return msgpack.ExtType(_ND, msgpack.packb([x.dtype.str, list(x.shape), np.ascontiguousarray(x).tobytes()]))
    if isinstance(x, np.generic):
        return msgpack.ExtType(_SCALAR, msgpack.packb([x.dtype.str, x.tobytes()]))
    raise TypeError(f"cannot record a {type(x).__name__} in a row")


def _ext(code, data):
    if code == _ND:
        dtype, shape, raw = msgpack.unpackb(data)
        return np.frombuffer(raw, dtype).reshape(shape).copy()
    if code == _SCALAR:
        dtype, raw = msgpack.unpackb(data)
        return np.frombuffer(raw, dtype)[0]
    return msgpack.ExtType(code, data)


def pack(carry_rows: list, rest: dict) -> tuple[bytes, bytes]:
    """One row, uncompressed (a snapshot: the world goes on updating its rows in place): its carry
    leaves' bytes back to back (their dtypes and shapes: ``layout``) and the rest."""
    return (b"".join(np.ascontiguousarray(x).tobytes() for x in carry_rows),
            msgpack.packb(rest, default=_default, use_bin_type=True))


def compress(raw: bytes, rest: bytes) -> bytes:
    return zlib.compress(msgpack.packb([raw, rest], use_bin_type=True), 1)


def unpack(blob: bytes, layout: list) -> dict:
    """A packed row: {"carry": [its leaves' rows], "world", "segment", "end"}."""
    raw, rest = msgpack.unpackb(zlib.decompress(blob), raw=False)
    rest = msgpack.unpackb(rest, ext_hook=_ext, raw=False, strict_map_key=False)
    carry, at = [], 0
    for dtype, shape in layout:
        dt = np.dtype(dtype)
        count = int(np.prod(shape, dtype=np.int64))
        carry.append(np.frombuffer(raw, dt, count, at).reshape(shape))
        at += count * dt.itemsize
    return {**rest, "carry": carry}


def layout(world, carry) -> list:
    """Each batched carry leaf's dtype and row shape: what a packed row's bytes are."""
    return [[x.dtype.str, list(x.shape[1:])] for x in _batched(carry, len(world.instances))]


def rows_file(evidence_dir: Path, key: str) -> Path:
    from adahvla_jax.evidence import safe_name
    return Path(evidence_dir).parent / ROWS / f"{safe_name(key)}{SUFFIX}"


def _batched(carry, n: int) -> list:
    import jax
    return [x for x in jax.tree_util.tree_leaves(carry) if getattr(x, "ndim", 0) and x.shape[0] == n]


class RowLog:
    """The recorded rows of a batch (every item's): a packed row per boundary, the world fields of
    each decision, written beside the evidence (``dirs``: each item's evidence folder) when the
    rollout ends."""

    def __init__(self, items, dirs):
        from concurrent.futures import ThreadPoolExecutor
        self.items, self.dirs = items, list(dirs)
        self.packer = ThreadPoolExecutor(1, thread_name_prefix="rows")  # zlib lets go of the GIL: off the boundary's path
        self.blobs: list[list] = [[] for _ in items]
        self.decisions: list[dict] = [{} for _ in items]
        self.lens: list[dict] = [{} for _ in items]  # b -> {list attribute: its length at the last blob}
        self.layout: list | None = None

    def _row(self, world, leaves, shared: dict, b: int, segment, end) -> bytes:
        per = {}
        for name in world.PER_ROW:
            if name in shared:  # the very array of a carry leaf (the boundary frame): stored once
                per[name] = ["carry", shared[name]]
                continue
            v = getattr(world, name)[b]
            if isinstance(v, list):  # append-only: the new tail since the previous blob
                start = self.lens[b].get(name, 0)
                per[name], self.lens[b][name] = [start, v[start:]], len(v)
            else:
                per[name] = v
        return self.packer.submit(compress, *pack([x[b] for x in leaves], {"world": per, "segment": segment, "end": end}))

    def capture(self, world, carry, sources: dict, segments: dict | None = None, ends: dict | None = None) -> None:
        """Every running row's blob at this boundary (packed in a thread). ``sources``: row -> None
        (its own row), an int (a base row it follows: the base's blob) or bytes (a replayed blob); ``segments``: the
        world's evidence of the segment just run, ``ends``: (status, reason) of rows it ended."""
        segments, ends = segments or {}, ends or {}
        raw = _batched(carry, len(world.instances))
        shared = {name: j for name in world.PER_ROW for j, x in enumerate(raw) if getattr(world, name) is x}
        leaves = [np.asarray(x) for x in raw]
        self.layout = self.layout or layout(world, carry)
        own: dict = {}
        for b, src in sorted(sources.items(), key=lambda kv: kv[1] is not None):  # own rows first
            if src is None or isinstance(src, (int, np.integer)):
                p = b if src is None else int(src)
                if p not in own:
                    own[p] = self._row(world, leaves, shared, p, segments.get(p), ends.get(p))
                blob = own[p]
                if p != b:
                    self.lens[b] = dict(self.lens[p])
            else:
                blob = src
                self.lens[b] = {n: len(getattr(world, n)[b]) for n in world.PER_ROW
                                if isinstance(getattr(world, n)[b], list)}
            self.blobs[b].append(blob)

    def decided(self, b: int, R: int, handoff: dict) -> None:
        self.decisions[b][R] = [handoff[k] for k in WORLD_FIELDS]

    def write(self, b: int) -> None:
        it = self.items[b]
        f = rows_file(self.dirs[b], it.key)
        f.parent.mkdir(parents=True, exist_ok=True)
        doc = {"key": it.key, "digest": it.digest, "instance": it.instance["id"], "seed": it.seed,
               "repeat": it.repeat, "layout": self.layout, "decisions": self.decisions[b],
               "rows": [x if isinstance(x, bytes) else x.result() for x in self.blobs[b]]}
        tmp = f.with_name(f.name + ".tmp")
        tmp.write_bytes(msgpack.packb(doc, use_bin_type=True, strict_types=False))
        os.replace(tmp, f)
        self.blobs[b], self.decisions[b] = [], {}

    def close(self) -> None:
        self.packer.shutdown(wait=False, cancel_futures=True)


def load(path) -> dict:
    return msgpack.unpackb(Path(path).read_bytes(), raw=False, strict_map_key=False)


class Replays:
    """The batch's replaying children: {row: its parent's record} (module docstring)."""

    def __init__(self, items, world, carry, enabled: bool, skip=()):
        self.rows: dict[int, dict] = {}
        self.refused: list[int] = []  # rows whose record was not their draw's
        if not enabled:
            return
        leaves, self.layout = None, layout(world, carry)
        for b, it in enumerate(items):
            if not getattr(it, "replay", None) or b in skip:
                continue
            rec = load(it.replay)
            if leaves is None:
                leaves = [np.asarray(x) for x in _batched(carry, len(world.instances))]
            first = unpack(rec["rows"][0], self.layout) if rec.get("layout") == self.layout and rec.get("rows") else None
            draw = (rec.get("digest"), rec.get("instance"), rec.get("seed"), rec.get("repeat"))
            if (first is None or draw != (it.shadow, it.instance["id"], it.seed, it.repeat)
                    or any(R >= len(rec["rows"]) for R in rec.get("decisions", {}))
                    or not all(np.array_equal(x[b], y) for x, y in zip(leaves, first["carry"]))):
                self.refused.append(b)
                continue
            self.rows[b] = rec
            self._set_world(world, b, first)

    def blob(self, b: int, R: int) -> bytes | None:
        rows = self.rows[b]["rows"]
        return rows[R] if R < len(rows) else None

    @staticmethod
    def detach(world) -> None:
        """New copies of the world's per-row arrays: a boundary's views hold rows of them, so a
        record written where no segment made new ones would change frames already shown."""
        for name in world.PER_ROW:
            rows = getattr(world, name)
            if isinstance(rows, np.ndarray):
                setattr(world, name, rows.copy())

    @staticmethod
    def _set_world(world, b: int, row: dict) -> None:
        for name in world.PER_ROW:
            rows, v = getattr(world, name), row["world"][name]
            if isinstance(v, list) and v and v[0] == "carry":
                v = row["carry"][v[1]]
            if isinstance(rows, np.ndarray):
                if not rows.flags.writeable:
                    rows = rows.copy()
                    setattr(world, name, rows)
                rows[b] = v
            elif isinstance(rows[b], list):
                start, tail = v
                rows[b][start:] = tail
            else:
                rows[b] = v

    def wakes(self, R: int, results: dict, items) -> list[int]:
        """The replaying rows that decide otherwise than the recorded rollout at R (or it decided
        nothing there, or they fail or stop); they no longer replay."""
        out = []
        for b, rec in list(self.rows.items()):
            r, theirs = results[items[b].key], rec["decisions"].get(R)
            if (not r.ok or r.handoff["stop"] or theirs is None or self.blob(b, R) is None
                    or [r.handoff[k] for k in WORLD_FIELDS] != theirs):
                out.append(b)
        return out

    def restore(self, world, carry, rows: list[int], R: int):
        """The recorded carry rows at boundary R put into ``rows``; they no longer replay."""
        if not rows:
            return carry
        recs = [unpack(self.blob(b, R), self.layout)["carry"] for b in rows]
        for b in rows:
            del self.rows[b]
        import jax
        n, idx = len(world.instances), np.array(rows)
        leaves, tree = jax.tree_util.tree_flatten(carry)
        out, j = [], 0
        for x in leaves:  # the batched ones, in _batched's order
            if getattr(x, "ndim", 0) and x.shape[0] == n:
                x = set_rows(x, idx, np.stack([r[j] for r in recs]))
                j += 1
            out.append(x)
        return jax.tree_util.tree_unflatten(tree, out)

    def advance(self, world, b: int, R: int):
        """After segment R: the world row of replaying row ``b`` set to the record's; returns the
        record's blob there, its segment evidence (None where the segment failed) and (status,
        reason) where the recorded rollout ended there (else None; then it no longer replays)."""
        blob = self.blob(b, R + 1)
        if blob is None:
            raise RuntimeError(f"row {b}'s record ends before the state after segment R_{R}")
        row = unpack(blob, self.layout)
        self._set_world(world, b, row)
        seg, end = row["segment"], row["end"]
        if end is not None:
            del self.rows[b]
        return blob, (None if seg is None else tuple(seg)), (None if end is None else tuple(end))
