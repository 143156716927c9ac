"""``navila-procedural``: a stand-in for a NaVILA-style mid-level VLA. NOT a learned model.

It sees only its own camera frames (segmentation and depth, as a perfect detector would label
them) and its instruction, never goal positions, and maps them to NaVILA's vocabulary. Each tick
it reduces the newest frame to per-object features (pixel count, mean bearing, nearest depth) and
keeps the last ``buffer`` frames' features: its visual buffer, which the harness may refresh.

Its limits are deliberate; they are what makes coordination matter (each has a test):

1. Good at one local instruction: "walk to the red sofa" with the sofa in view or found by
   turning gets it there and it stops.
2. Worse on long multi-stage instructions: given several clauses it heads for whichever mentioned
   target is nearest in view, ignoring their order.
3. Stops when any landmark it was told of is near, whether or not it is the one that matters, and
   stops for good once it has passed a doorway it was told of.

Limits 2 and 3 are a probability, not a certainty: on each instance, with probability
``p_ordered`` (drawn once per instance from its PRNG key at ``init``) it carries a long instruction
as a strong VLA would. It then attends to one clause at a time in the instruction's order, and at
an intermediate clause's landmark (near) or doorway (passed) it moves on to the next clause instead
of stopping; only the last clause's target stops it. Limits 1, 4 and 5 hold either way. With one
clause per query (a harness that plans) the two behaviours are the same. ``p_ordered=0`` is the
old behaviour exactly; 0.5 by default: half the instances get a VLA that follows the whole
instruction, the other half one that fails on it in the ways above.
4. Loses a target that leaves its view: it keeps no map, and once the target is out of its attended
   frames it searches by turning toward the clause's hint (default: left), not toward where the
   target went.
5. Misled by stale frames: it acts on the newest buffered frame that shows its target, without
   compensating for its own motion since, so old frames (e.g. from before a goal change) send it
   the wrong way or make it stop early.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs_mjx.go2 import constants as C
from envs_mjx.go2.language import parse_instruction
from executors import base as B

MAX_CLAUSES = 6
N_CODES = 16 * len(C.CLASSES)  # (class, colour) bins of the semantic code
VERBS = ("none", "go_through", "walk_to", "stop_by", "find", "unknown")
TURNS = ("", "left", "right", "around")
ORDER_STREAM = 0x0D  # fold_in tag of the per-instance draw of `ordered`


@dataclass(frozen=True)
class NavilaConfig:
    width: int = 40
    height: int = 30
    buffer: int = 8  # frames in the visual buffer
    noise: float = 0.04  # chance that a new action is a random small turn
    min_pixels: int = 2  # pixels for a target to count as seen
    deadband_deg: float = 12.0  # turn only when the target is further off-centre than this
    door_commit_dist: float = 0.9  # once the doorway mat is this near and ahead, walk through
    door_forward_moves: int = 2  # forward 75 cm moves that carry it through a doorway
    p_ordered: float = 0.5  # per instance: follows the clauses in order (limits 2 and 3 lifted)


@struct.dataclass
class NavilaState:
    """Per-instance executor memory. Shapes: [B, K, N_CODES] for the buffer, [B] otherwise."""

    count: jnp.ndarray  # pixels of each code in each buffered frame
    bearing: jnp.ndarray  # mean bearing (rad, left positive) of each code
    near: jnp.ndarray  # nearest depth (m) of each code
    ahead: jnp.ndarray  # [B, K] free depth straight ahead
    length: jnp.ndarray  # valid buffered frames
    action: jnp.ndarray
    remaining: jnp.ndarray  # ticks left of the current action
    stopped: jnp.ndarray
    door_moves: jnp.ndarray  # forward moves left of a committed doorway passage
    door_done: jnp.ndarray
    key: jnp.ndarray
    ordered: jnp.ndarray  # [B] bool: this instance follows its clauses in order (drawn at init)
    clause: jnp.ndarray  # [B] int32: with ordered, the clause it is on (first target clause >= it)
    fault: jnp.ndarray  # the decision's own output was non-finite (a learned head's logits); latched


def _stop_distance_table() -> np.ndarray:
    table = np.full(N_CODES, 0.8, np.float32)
    for k, cls in enumerate(C.CLASSES):
        if cls in C.LANDMARK_CLASSES:
            table[16 * k:16 * (k + 1)] = C.LANDMARK_CLASSES[cls][1]
    return table


class NavilaProcedural:
    name = "navila-procedural"
    world = "navigation"

    def __init__(self, config: NavilaConfig = NavilaConfig()):
        self.config = config
        hf = math.tan(math.radians(C.CAMERA_HFOV_DEG) / 2)
        u = (np.arange(config.width) + 0.5) / config.width * 2 - 1
        self._azimuth = np.arctan(-u * hf).astype(np.float32)  # per column, left positive
        self._stop = _stop_distance_table()

    # ---- host side -------------------------------------------------------------------------
    def encode(self, text: str) -> dict[str, np.ndarray]:
        verb = np.zeros(MAX_CLAUSES, np.int32)
        code = np.full(MAX_CLAUSES, -1, np.int32)
        turn = np.zeros(MAX_CLAUSES, np.int32)
        clauses = parse_instruction(text)[:MAX_CLAUSES]
        for k, c in enumerate(clauses):
            verb[k] = VERBS.index(c.verb) if c.verb in VERBS else VERBS.index("unknown")
            if c.cls:
                code[k] = C.semantic_code(c.cls, c.color) - C.SEG_OBJECT_BASE
            turn[k] = TURNS.index(c.turn) if c.turn in TURNS else 0
        return {"verb": verb, "code": code, "turn": turn}

    def init(self, batch: int, seed) -> NavilaState:
        K = self.config.buffer
        z = lambda *s, d=jnp.float32: jnp.zeros((batch, *s), d)  # noqa: E731
        keys = jax.random.split(jax.random.PRNGKey(seed), batch) if np.ndim(seed) == 0 else seed
        # its own stream (fold_in), so the per-tick draws from `key` are those of p_ordered=0
        u = jax.vmap(lambda k: jax.random.uniform(jax.random.fold_in(k, ORDER_STREAM)))(jnp.asarray(keys))
        return NavilaState(count=z(K, N_CODES), bearing=z(K, N_CODES), near=z(K, N_CODES) + C.CAMERA_RANGE,
                           ahead=z(K), length=z(d=jnp.int32), action=z(d=jnp.int32),
                           remaining=z(d=jnp.int32), stopped=z(d=bool), door_moves=z(d=jnp.int32),
                           door_done=z(d=bool), key=keys, ordered=u < self.config.p_ordered,
                           clause=z(d=jnp.int32), fault=z(d=bool))

    # ---- pure JAX ----------------------------------------------------------------------------
    def features(self, frames: B.Frames):
        """Per-code pixel count, mean bearing and nearest depth of each frame: [B, N_CODES]."""
        cfg = self.config
        seg = frames.segmentation.reshape(frames.segmentation.shape[0], -1)
        depth = frames.depth.reshape(seg.shape)
        az = jnp.tile(jnp.asarray(self._azimuth), cfg.height)
        idx = seg.astype(jnp.int32) - C.SEG_OBJECT_BASE
        idx = jnp.where((idx >= 0) & (idx < N_CODES), idx, N_CODES)  # N_CODES: not an object

        def one(i, d):
            cnt = jax.ops.segment_sum(jnp.ones_like(d), i, N_CODES + 1)[:N_CODES]
            s = jax.ops.segment_sum(az, i, N_CODES + 1)[:N_CODES]
            near = jax.ops.segment_min(d, i, N_CODES + 1)[:N_CODES]
            return cnt, s / jnp.maximum(cnt, 1), jnp.minimum(near, C.CAMERA_RANGE)
        cnt, bearing, near = jax.vmap(one)(idx, depth)
        h, w = cfg.height, cfg.width
        centre = frames.depth[:, h // 3: 2 * h // 3, 2 * w // 5: 3 * w // 5]
        return cnt, bearing, near, centre.min(axis=(1, 2))

    def act(self, state: NavilaState, frames: B.Frames, query: dict, context: B.Context, tick=0):
        cfg = self.config
        K = cfg.buffer
        reset = context.refresh | context.new_query
        length = jnp.where(context.refresh, 0, state.length)
        cnt, bearing, near, ahead = self.features(frames)
        push = lambda buf, x: jnp.concatenate([x[:, None], buf[:, :-1]], axis=1)  # noqa: E731
        state = state.replace(
            count=push(state.count, cnt), bearing=push(state.bearing, bearing), near=push(state.near, near),
            ahead=push(state.ahead, ahead), length=jnp.minimum(length + 1, K),
            stopped=state.stopped & ~reset, remaining=jnp.where(reset, 0, state.remaining),
            door_moves=jnp.where(reset, 0, state.door_moves), door_done=state.door_done & ~reset)
        decide = (state.remaining <= 0) & ~state.stopped
        key, k_noise, k_pick = jax.vmap(lambda k: jax.random.split(k, 3))(state.key).transpose(1, 0, 2)
        clause = jnp.where(context.new_query, 0, state.clause)
        choose = lambda cl, dm, dd: jax.vmap(self._choose)(  # noqa: E731
            state.count, state.bearing, state.near, state.ahead, state.length, context.n_frames,
            _one_clause(query["verb"], query["code"], cl, state.ordered), query["code"], query["turn"],
            dm, dd, k_noise, k_pick)
        new_action, door_moves, door_done, ok = choose(clause, state.door_moves, state.door_done)
        # ordered: a stop at an intermediate clause's target is that clause done; go on to the next
        current = _current(query["verb"], query["code"], clause)
        move_on = state.ordered & (new_action == B.STOP) & (current < _last(query["verb"], query["code"]))
        clause = jnp.where(move_on, current + 1, clause)
        cleared = door_done & ~move_on
        on_action, on_moves, on_done, on_ok = choose(clause, jnp.where(move_on, 0, door_moves), cleared)
        ok = jnp.where(move_on, on_ok, ok)
        new_action = jnp.where(move_on, on_action, new_action)
        door_moves = jnp.where(move_on, on_moves, door_moves)
        door_done = jnp.where(move_on, on_done, door_done)
        action = jnp.where(decide, new_action, jnp.where(state.stopped, B.STOP, state.action))
        remaining = jnp.where(decide, jnp.asarray(B.DURATION_TICKS)[action], state.remaining) - 1
        state = state.replace(
            action=action, remaining=remaining, key=key,
            stopped=state.stopped | (decide & (new_action == B.STOP)),
            door_moves=jnp.where(decide, door_moves, state.door_moves),
            door_done=jnp.where(decide, door_done, state.door_done),
            clause=jnp.where(decide, clause, jnp.where(context.new_query, 0, state.clause)),
            fault=state.fault | (decide & ~ok))
        return state, action

    def _choose(self, count, bearing, near, ahead, length, n_frames, verb, code, turn,
                door_moves, door_done, k_noise, k_pick):
        """One instance's next action from its buffer (K frames, newest first) and instruction, and
        whether the output it came from was finite (always, here: a learned head overrides this)."""
        cfg = self.config
        K = cfg.buffer
        valid_frame = jnp.arange(K) < jnp.minimum(length, jnp.clip(n_frames, 1, K))
        is_target = (verb > 0) & (verb < VERBS.index("unknown")) & (code >= 0)
        safe = jnp.clip(code, 0, N_CODES - 1)
        seen = (count[:, safe] >= cfg.min_pixels) & valid_frame[:, None] & is_target[None]  # [K, C]
        latest = jnp.argmax(seen, axis=0)  # newest frame that shows each clause's target
        visible = seen.any(axis=0)
        t_bearing = bearing[latest, safe]
        t_near = near[latest, safe]
        n_targets = is_target.sum()
        # Limit 2: with several clauses, attend to the nearest visible mentioned target.
        dist_key = jnp.where(visible, t_near, jnp.inf)
        chosen = jnp.where(n_targets > 1, jnp.argmin(dist_key), jnp.argmax(is_target))
        is_door = (safe // 16) == C.CLASSES.index("doorway")
        stop_dist = jnp.asarray(self._stop)[safe]
        # Limit 3: stop when any mentioned landmark (not a doorway) is near.
        near_any = (visible & ~is_door & (t_near < stop_dist)).any()
        c_visible, c_bearing, c_near = visible[chosen], t_bearing[chosen], t_near[chosen]
        c_door = is_door[chosen] & (verb[chosen] == VERBS.index("go_through"))
        deadband = math.radians(cfg.deadband_deg)
        mag = jnp.abs(c_bearing)
        turn_step = jnp.where(mag > math.radians(37.5), 2, jnp.where(mag > math.radians(22.5), 1, 0))
        toward = jnp.where(c_bearing > 0, B.LEFT15 + turn_step, B.RIGHT15 + turn_step)
        fwd = jnp.where(c_near > 2.2, B.FWD75, jnp.where(c_near > 1.4, B.FWD50, B.FWD25))
        approach = jnp.where(mag > deadband, toward, fwd)
        commit = (c_door & c_visible & (c_near < cfg.door_commit_dist) & (mag < math.radians(20))
                  & (door_moves == 0) & ~door_done)
        # Limit 4: out of sight means searching toward the clause's hint, default left.
        hint = turn[chosen]
        search = jnp.where(hint == TURNS.index("right"), B.RIGHT45, B.LEFT45)
        explore = jnp.where(ahead[0] > 1.5, B.FWD75, B.LEFT45)  # nothing it understands: wander
        action = jnp.where(n_targets == 0, explore, jnp.where(c_visible, approach, search))
        action = jnp.where(commit, B.FWD75, action)
        door_moves = jnp.where(commit, cfg.door_forward_moves - 1, door_moves)
        action = jnp.where(near_any & ~commit, B.STOP, action)
        passing = door_moves > 0
        action = jnp.where(passing & ~commit, B.FWD75, action)
        door_done_new = door_done | (passing & ~commit & (door_moves == 1))
        action = jnp.where(door_done & ~passing & ~commit, B.STOP, action)
        door_moves = jnp.where(passing & ~commit, door_moves - 1, door_moves)
        noisy = jax.random.uniform(k_noise) < cfg.noise
        random_turn = jnp.asarray([B.LEFT15, B.RIGHT15, B.LEFT30, B.RIGHT30])[jax.random.randint(k_pick, (), 0, 4)]
        action = jnp.where(noisy & (action != B.STOP) & ~passing & ~commit, random_turn, action)
        return action, door_moves, door_done_new, jnp.bool_(True)


def _is_target(verb, code):
    return (verb > 0) & (verb < VERBS.index("unknown")) & (code >= 0)


def _current(verb, code, clause):
    """[B] the first target clause at or after ``clause`` (MAX_CLAUSES when none is left)."""
    k = jnp.arange(MAX_CLAUSES)
    ok = _is_target(verb, code) & (k[None] >= clause[:, None])
    return jnp.where(ok.any(-1), jnp.argmax(ok, -1), MAX_CLAUSES)


def _last(verb, code):
    """[B] the last target clause (-1 when there is none)."""
    k = jnp.arange(MAX_CLAUSES)
    return jnp.max(jnp.where(_is_target(verb, code), k[None], -1), -1)


def _one_clause(verb, code, clause, ordered):
    """The verbs an ordered instance attends to: only its current clause's (all of them otherwise)."""
    keep = jnp.arange(MAX_CLAUSES)[None] == _current(verb, code, clause)[:, None]
    return jnp.where(ordered[:, None] & ~keep, 0, verb)
