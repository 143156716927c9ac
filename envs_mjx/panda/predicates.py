"""Goal predicates (On, In, Open, Closed, Not) as one function of qpos for numpy and JAX.

Success is decided on the state, never on what a policy reports. Goals are compiled once per
instance into fixed-size integer tables, so the same evaluation runs as numpy on the C engine's
states and as pure JAX (pass ``xp=jax.numpy``) inside a jitted segment, with the batch of instances
as data. Stages carry a dependency matrix: a stage counts as done only once the stages it requires
are done (latched), which is how L2's "open the drawer before putting the egg in" is scored.

Geometry is read from qpos alone: objects are free bodies of the world (qpos xyz is their centre),
the drawer's frame moves by its slide joint, container poses are per-instance constants.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs_mjx.panda import constants as C

OPS = ("True", "On", "In", "Open", "Closed")
OP_TRUE, OP_ON, OP_IN, OP_OPEN, OP_CLOSED = range(len(OPS))
PLACES = C.CONTAINER_NAMES + ("drawer",)  # then one place per object slot (On <object>)
N_PLACES = len(PLACES) + C.N_OBJECTS
MAX_GOAL, MAX_STAGES, MAX_STAGE_PREDS = 8, 6, 3

# Tolerances (metres). On: the object's resting bottom within [-LOW, HIGH] of the surface.
ON_LOW, ON_HIGH = 0.015, 0.02
PLATE_RIM = 0.04  # In on a wall-less container: no higher than this above its surface


@dataclass(frozen=True)
class GoalTables:
    """One instance's goals, or a batch of them (leading axis B) after ``stack``.

    goal: [PG, 4] int32 (op, subject slot, place, negate); stage: [S, PS, 4]; requires: [S, S]
    bool (row s: the stages s needs first); stage_used: [S] bool; low/ext: [O] an object's resting
    half-height and largest half-extent; static_places: [len(PLACES) - 1, 5] (cx, cy, hx, hy,
    floor z) of the containers; rims: [len(PLACES)] rim z above floor."""

    goal: np.ndarray
    stage: np.ndarray
    requires: np.ndarray
    stage_used: np.ndarray
    low: np.ndarray
    ext: np.ndarray
    static_places: np.ndarray
    rims: np.ndarray

    @staticmethod
    def stack(tables: list["GoalTables"]) -> "GoalTables":
        return GoalTables(*(np.stack([getattr(t, f) for t in tables]) for f in GoalTables.__dataclass_fields__))


def _object_dims(name: str, kind: str):
    from envs_mjx.panda.world import object_look
    size, _ = object_look(name)
    if kind == "box":
        return size[0], size[0] * 3 ** 0.5
    if kind == "sphere":
        return size[0], size[0]
    return size[0], size[0] + size[1]  # capsule lying on its side; standing it is taller


def _row(term, slot_of) -> list[int]:
    neg = 0
    if term[0] == "Not":
        term, neg = term[1], 1
    op = OPS.index(term[0])
    if op in (OP_OPEN, OP_CLOSED):
        return [op, 0, 0, neg]
    subj, place = slot_of[term[1]], term[2]
    target = PLACES.index(place) if place in PLACES else len(PLACES) + slot_of[place]
    return [op, subj, target, neg]


def _rows(terms, n, slot_of):
    out = np.zeros((n, 4), np.int32)  # op 0: always true
    if len(terms) > n:
        raise ValueError(f"{len(terms)} predicates, at most {n}")
    for k, t in enumerate(terms):
        out[k] = _row(t, slot_of)
    return out


def compile_goals(inst: dict) -> GoalTables:
    slot_of = {o["name"]: k for k, o in enumerate(inst["objects"])}
    stages = inst["stages"]
    if len(stages) > MAX_STAGES:
        raise ValueError(f"{len(stages)} stages, at most {MAX_STAGES}")
    stage = np.zeros((MAX_STAGES, MAX_STAGE_PREDS, 4), np.int32)
    req = np.zeros((MAX_STAGES, MAX_STAGES), bool)
    used = np.zeros(MAX_STAGES, bool)
    for s, st in enumerate(stages):
        stage[s] = _rows(st["goal"], MAX_STAGE_PREDS, slot_of)
        req[s, st["requires"]] = True
        used[s] = True
    dims = [_object_dims(o["name"], kind) for o, (_, kind) in zip(inst["objects"], C.OBJECT_SLOTS)]
    static = []
    rims = []
    for name in C.CONTAINER_NAMES:
        inner, floor_t, wall_h, _, _ = C.CONTAINERS[name]
        x, y = inst["containers"][name]
        static.append([x, y, inner, inner, floor_t])
        rims.append(wall_h if wall_h > 0 else PLATE_RIM)
    rims.append(C.DRAWER_WALL_H)
    return GoalTables(goal=_rows(inst["goal"], MAX_GOAL, slot_of), stage=stage, requires=req,
                      stage_used=used, low=np.array([d[0] for d in dims]), ext=np.array([d[1] for d in dims]),
                      static_places=np.array(static), rims=np.array(rims))


def object_positions(qpos, xp=np):
    """[..., O, 3] centres of the object slots from qpos [..., nq]."""
    from envs_mjx.panda.world import build_model
    _, slots = build_model()
    return xp.stack([qpos[..., a:a + 3] for a in slots.object_qadr], axis=-2)


def drawer_slide(qpos):
    from envs_mjx.panda.world import build_model
    _, slots = build_model()
    return qpos[..., slots.drawer_qadr]


def places(qpos, t: GoalTables, xp=np):
    """[B, N_PLACES, 6] (cx, cy, hx, hy, floor z, rim z) of every place in the current state."""
    pos = object_positions(qpos, xp)
    q = drawer_slide(qpos)
    B = qpos.shape[0]
    sp = xp.asarray(t.static_places)
    cont = xp.concatenate([sp, (sp[..., 4] + xp.asarray(t.rims)[..., :len(C.CONTAINER_NAMES)])[..., None]], -1)
    ix, iy = C.DRAWER_INNER
    drawer = xp.stack([C.CABINET_POS[0] - q, xp.full((B,), C.CABINET_POS[1]), xp.full((B,), ix),
                       xp.full((B,), iy), xp.full((B,), C.DRAWER_FLOOR_Z),
                       xp.full((B,), C.DRAWER_FLOOR_Z + C.DRAWER_WALL_H)], -1)[:, None]
    low = xp.asarray(t.low)
    top = pos[..., 2] + low
    half = 0.7 * low
    objs = xp.stack([pos[..., 0], pos[..., 1], half, half, top, top], -1)
    return xp.concatenate([cont, drawer, objs], axis=1)


def evaluate(qpos, rows, t: GoalTables, xp=np):
    """Truth of predicate rows [B, P, 4] in the state qpos [B, nq]: [B, P] bool (op 0 is true)."""
    pos = object_positions(qpos, xp)
    pl = places(qpos, t, xp)
    rows = xp.asarray(rows)
    op, subj, tgt, neg = rows[..., 0], rows[..., 1], rows[..., 2], rows[..., 3]
    a = xp.take_along_axis(pos, subj[..., None], axis=1)  # [B, P, 3]
    low = xp.take_along_axis(xp.asarray(t.low), subj, axis=1)
    ext = xp.take_along_axis(xp.asarray(t.ext), subj, axis=1)
    p = xp.take_along_axis(pl, tgt[..., None], axis=1)  # [B, P, 6]
    inside = (xp.abs(a[..., 0] - p[..., 0]) <= p[..., 2]) & (xp.abs(a[..., 1] - p[..., 1]) <= p[..., 3])
    gap = a[..., 2] - low - p[..., 4]  # resting bottom above the surface
    on = inside & (gap >= -ON_LOW) & (gap <= ext - low + ON_HIGH)
    within = inside & (gap >= -ON_LOW) & (a[..., 2] <= p[..., 5] + ON_HIGH)
    q = drawer_slide(qpos)[:, None]
    val = xp.where(op == OP_ON, on, xp.where(op == OP_IN, within, xp.where(
        op == OP_OPEN, q >= C.OPEN_THRESHOLD, xp.where(op == OP_CLOSED, q <= C.CLOSED_THRESHOLD, True))))
    return xp.where(op == OP_TRUE, True, val != (neg == 1))


def success(qpos, t: GoalTables, xp=np):
    """[B] bool: every goal predicate holds."""
    return evaluate(qpos, t.goal, t, xp).all(axis=-1)


def stages_now(qpos, t: GoalTables, xp=np):
    """[B, S] bool: each stage's predicates hold now (unused stages: false)."""
    B, S, PS, _ = t.stage.shape
    v = evaluate(qpos, xp.reshape(xp.asarray(t.stage), (B, S * PS, 4)), t, xp)
    return xp.reshape(v, (B, S, PS)).all(axis=-1) & xp.asarray(t.stage_used)


def advance_stages(done, now, t: GoalTables, xp=np):
    """Latch stages [B, S] that hold now and whose required stages were already done."""
    ready = ~(xp.asarray(t.requires) & ~done[:, None, :]).any(axis=-1)
    return done | (now & ready)
