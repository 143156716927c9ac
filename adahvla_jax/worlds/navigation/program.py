"""The navigation world's program, as the rollout engine drives it: NavBatch, its segment, metrics.

A world owns what differs between robots: building the batch, the segment between boundaries,
what a harness observes (frame, executor feedback, proprioception), what the oracle reasoner
may know (``truth``), and the episode's metrics. The engine's loop (adahvla_jax.engine) is the same
for every world.
"""

from __future__ import annotations

import math

import jax
import numpy as np

from adahvla_jax.worlds.boundary_frames import BoundaryFrames
from adahvla_jax.worlds.navigation.segment import CAMERAS, make_segment
from envs_mjx.go2 import constants as C
from envs_mjx.go2.nav_env import BatchConfig, NavBatch
from envs_mjx.go2.nav_task import episode_metrics, goal_progress
from executors.base import ACTIONS
from executors.locomotion import for_body
from harness.api import Frame, Observation
from harness.reasoners.base import FrameView


class NavWorld:
    PER_ROW = ("pose", "paths", "feedback", "seg", "depth", "gid")  # per-row bookkeeping a forked child takes from its base (adahvla_jax.follow)
    dt = C.TICK_S * C.TICKS_PER_DECISION  # seconds per decision

    def __init__(self, suite: dict, env_config, instances: list[dict], executor):
        self.layouts = {lay["name"]: lay for lay in suite["layouts"]}
        self.max_seconds, self.max_decisions = suite["max_sim_seconds"], suite["max_decisions"]
        self.instances = instances
        self.env = NavBatch(BatchConfig(body=env_config.body, backend=env_config.backend, width=env_config.width,
                                        height=env_config.height, nthread=env_config.nthread),
                            instances, self.layouts)
        self.segment = make_segment(self.env, executor, for_body(env_config.body, self.env.model,
                                                                 env_config.locomotion))
        B = len(instances)
        self.start = np.array([i["start"] for i in instances])
        self.pose = self.start.copy()
        self.paths = [[self.start[b, :2]] for b in range(B)]
        self.feedback = [{"stopped": False, "last_action": "", "actions": []} for _ in range(B)]
        self.rendered = BoundaryFrames(self.env, CAMERAS["image"])  # lit RGB of any boundary, on demand

    def truth(self, b: int) -> dict:
        inst = self.instances[b]
        return {"instance": inst, "layout": self.layouts[inst["layout"]]}

    def init(self, keys):
        carry = self.segment.init(keys)
        self.seg, self.depth, self.gid = (np.asarray(x) for x in jax.device_get(carry[2]))
        self._qpos = self.env.physics.qpos(carry[0])
        return carry

    def views(self, R: int, t: float, live) -> dict:
        """FrameView per live instance at this boundary (the reasoner's and the harness's frame);
        its state is kept for ``rendered``."""
        self.rendered.keep(R, self._qpos)
        rgb = dict(zip(live, self.env.rgb(self.gid[live], self.depth[live], live)))  # live rows only
        return {b: FrameView(R, t, rgb[b], self.depth[b], self.seg[b],
                             {"odometry": _odometry(self.start[b], self.pose[b]), "speed": 0.0},
                             self.pose[b].copy()) for b in live}

    def observation(self, b: int, v: FrameView) -> Observation:
        return Observation(v.request_id, v.time, Frame(v.request_id, v.time, v.rgb, v.depth, v.segmentation),
                           self.feedback[b], v.proprioception)

    def pose_record(self, b: int):
        return self.pose[b]

    def run(self, carry, query, ctx, active):
        """One segment; returns (carry, finite [B], per-instance evidence (actions, poses))."""
        carry, bd = self.segment.run(carry, query, ctx, active)
        self.seg, self.depth, self.gid = bd.segmentation, bd.depth, bd.gid
        self._qpos = self.env.physics.qpos(carry[0])
        self.executor_fault = bd.executor_fault  # the engine's failure reason for those
        stopped = np.asarray(jax.device_get(carry[1].stopped))
        records = {}
        for b in np.flatnonzero(active & bd.finite):
            names = [ACTIONS[a] for a in bd.actions[:, b]]
            self.feedback[b] = {"stopped": bool(stopped[b]), "last_action": names[-1], "actions": names}
            self.paths[b].extend(bd.poses[:, b, :2])
            self.pose[b] = bd.poses[-1, b]
            records[b] = (names, bd.poses[:, b])
        return carry, bd.finite, records

    def outcome(self, b: int, declared: bool, failed: bool) -> tuple[dict, int, np.ndarray]:
        """(metrics, goals reached in order, path) of one finished rollout."""
        path = np.array(self.paths[b])
        metrics = {} if failed else episode_metrics(self.instances[b], path, declared)
        return metrics, goal_progress(self.instances[b], path), path

    def close(self):
        self.env.close()


def _odometry(start, pose):
    """Pose relative to the start, in the start frame: what the robot's odometry reports."""
    dx, dy = pose[0] - start[0], pose[1] - start[1]
    c, s = math.cos(-start[2]), math.sin(-start[2])
    yaw = (pose[2] - start[2] + math.pi) % (2 * math.pi) - math.pi
    return [float(c * dx - s * dy), float(s * dx + c * dy), float(yaw)]
