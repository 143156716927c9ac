"""The Panda table-top world's program, as the rollout engine drives it (see the navigation world's).

Success is decided on the state with the goal predicates (``envs_mjx.panda.predicates``): an
episode succeeds when the harness declared completion AND every goal predicate holds in the state
at that boundary, as in navigation. Stage progress is latched at each boundary in dependency order.
"""

from __future__ import annotations

import jax
import numpy as np

from adahvla_jax.worlds.boundary_frames import BoundaryFrames
from adahvla_jax.worlds.tabletop.segment import CAMERAS, ee_pose, make_arm_segment
from envs_mjx.panda import constants as C
from envs_mjx.panda import predicates as P
from envs_mjx.panda.batch import BatchConfig, PandaBatch
from executors.arm import ArmIK
from executors.skills import SKILLS
from harness.api import Frame, Observation
from harness.reasoners.base import FrameView

HOLDING_WIDTH = (0.01, 0.075)  # finger gap (m) of a closed hand around an object


class ArmWorld:
    PER_ROW = ("qpos", "done", "paths", "ee", "feedback", "seg", "depth", "gid")  # per-row bookkeeping a forked child takes from its base (adahvla_jax.follow)
    dt = C.DECISION_STEPS * C.CONTROL_DT

    def __init__(self, suite: dict, env_config, instances: list[dict], executor):
        self.instances = instances
        cfg = BatchConfig(backend=env_config.backend, camera="agentview", width=env_config.width,
                          height=env_config.height, nthread=env_config.nthread)
        self.env = PandaBatch(cfg, instances)
        self.segment = make_arm_segment(self.env, executor, ArmIK())
        self.max_seconds = suite["max_steps"] * suite["control_dt"]
        self.max_decisions = int(round(self.max_seconds / self.dt))
        B = len(instances)
        self.qpos = np.asarray(self.env.qpos0, np.float64).copy()
        self.done = np.zeros((B, P.MAX_STAGES), bool)
        self.paths: list[list] = [[] for _ in range(B)]
        self.ee = np.zeros((B, 4))
        self.feedback = [{"stopped": False, "failed": False, "skill": "idle", "holding": False} for _ in range(B)]
        self.rendered = BoundaryFrames(self.env, CAMERAS["image"])  # the agent view of any boundary, on demand

    def truth(self, b: int) -> dict:
        return {"instance": self.instances[b]}

    def init(self, keys):
        carry = self.segment.init(keys)
        self.seg, self.depth, self.gid = (np.asarray(x) for x in jax.device_get(carry[2]))
        self.ee = np.array(ee_pose(self.qpos.astype(np.float32)), np.float64)
        for b in range(len(self.instances)):
            self.paths[b].append(self.ee[b, :3].copy())
        self._latch(np.ones(len(self.instances), bool))
        return carry

    def _latch(self, mask):
        now = P.stages_now(self.qpos, self.env.goals)
        self.done = np.where(mask[:, None], P.advance_stages(self.done, now, self.env.goals), self.done)

    def views(self, R: int, t: float, live) -> dict:
        self.rendered.keep(R, self.qpos)
        rgb = dict(zip(live, self.env.rgb(self.gid[live], self.depth[live], live)))  # live rows only
        return {b: FrameView(R, t, rgb[b], self.depth[b], self.seg[b], self._proprio(b), self.qpos[b].copy())
                for b in live}

    def _proprio(self, b: int) -> dict:
        x, y, z, w = (float(a) for a in self.ee[b])
        return {"ee": [x, y, z], "gripper": w}

    def observation(self, b: int, v: FrameView) -> Observation:
        return Observation(v.request_id, v.time, Frame(v.request_id, v.time, v.rgb, v.depth, v.segmentation),
                           self.feedback[b], v.proprioception)

    def pose_record(self, b: int):
        return self.ee[b]

    def run(self, carry, query, ctx, active):
        carry, bd = self.segment.run(carry, query, ctx, active)
        self.seg, self.depth, self.gid = bd.segmentation, bd.depth, bd.gid
        self.executor_fault = bd.executor_fault  # the engine's failure reason for those
        ok = active & bd.finite
        self.qpos[ok] = bd.qpos[ok]
        self._latch(ok)
        records = {}
        for b in np.flatnonzero(ok):
            names = [SKILLS[k] for k in bd.skills[:, b]]
            self.ee[b] = bd.poses[-1, b]
            self.paths[b].extend(bd.poses[:, b, :3])
            holding = bool(HOLDING_WIDTH[0] < self.ee[b, 3] < HOLDING_WIDTH[1])
            self.feedback[b] = {"stopped": bool(bd.stopped[b]), "failed": bool(bd.failed[b]),
                                "skill": names[-1], "holding": holding}
            records[b] = (names, bd.poses[:, b])
        return carry, bd.finite, records

    def outcome(self, b: int, declared: bool, failed: bool) -> tuple[dict, int, np.ndarray]:
        goals = P.GoalTables(*(getattr(self.env.goals, f)[b:b + 1] for f in P.GoalTables.__dataclass_fields__))
        holds = bool(P.success(self.qpos[b:b + 1], goals)[0])
        n_stages = len(self.instances[b]["stages"])
        stages = int(self.done[b, :n_stages].sum())
        now = P.stages_now(self.qpos[b:b + 1], goals)[0, :n_stages]
        path = np.array(self.paths[b])
        metrics = {} if failed else {
            "success": bool(declared and holds), "goal_condition": holds, "declared_complete": declared,
            "stages_done": stages, "stage_fraction": stages / n_stages,
            # per stage: reached at some point (latched, in order) and still holding at the end
            "stage_reached": [bool(x) for x in self.done[b, :n_stages]], "stage_holds": [bool(x) for x in now],
            "path_length": float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) if len(path) > 1 else 0.0}
        return metrics, stages, path

    def close(self):
        self.env.close()
