"""The engine's reasoner service gives a non-privileged backend no instance or ground-truth field."""

import numpy as np
import pytest

from adahvla_jax.reasoner_service import Reasoners
from harness.reasoners.base import FrameView


class Spy:
    name = "spy"

    def __init__(self, privileged):
        self.privileged = privileged
        self.calls = []

    def answer(self, kind, payload, frames, key, truth=None):
        self.calls.append((kind, payload, frames, key, truth))
        return {"reached": False, "visible": False, "direction": "unknown", "evidence": ""}


def _serve(backend):
    frames = {R: FrameView(R, 1.5 * R, np.zeros((4, 4, 3), np.uint8), np.ones((4, 4), np.float32),
                           np.zeros((4, 4), np.int16), {"odometry": [0.1 * R, 0.0, 0.0]},
                           np.array([5.0 + R, 2.0, 0.3])) for R in range(3)}
    truth = {"instance": {"id": "nav-001", "goals": [{"point": [1.0, 2.0]}]}, "layout": {"name": "L"}}
    return Reasoners(backend, [frames], [truth], ["nav-001/r0"], {"cand/nav-001/r0": 0})


@pytest.mark.parametrize("privileged", [False, True])
def test_only_a_privileged_backend_gets_truth_and_true_poses(privileged):
    spy = Spy(privileged)
    _serve(spy)("cand/nav-001/r0", "goal_status", {"goal": {"target": "red sofa"}, "frames": [0, 2]})
    (kind, payload, frames, key, truth), = spy.calls
    assert kind == "goal_status" and key == "nav-001/r0" and [f.request_id for f in frames] == [0, 2]
    assert all(f.proprioception["odometry"] is not None for f in frames)  # what the harness received
    if privileged:
        assert truth["instance"]["id"] == "nav-001"
        assert all(f.pose is not None for f in frames)
    else:
        assert truth is None
        assert all(f.pose is None for f in frames)
