"""The executor that collects a pixel VLA's training data inside the real segment (DAgger).

``Teacher(expert, student, calls, frame_every)`` runs a procedural expert (privileged: it reads the
segmentation ray-cast) and a pixel student (interface v2: executors.chunked) side by side at every
executor call. Per instance, ``drive`` (set by the host after ``init``) says whose action the robot
executes: the expert's (behaviour cloning) or the student's (DAgger: the expert only labels the
states the student visits). Each call it records, for the segment in progress, what the student
was shown (its cameras' RGB and the state, at every call that has a new frame) and the expert's
action (the label); the host reads the records after every segment and restarts the count
(``drained``). Nothing is recorded of the world itself: images, state, tokens, labels.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import jax.numpy as jnp
from flax import struct

from executors.base import Context, Frames


@dataclass(frozen=True)
class TeacherConfig:
    expert: str
    student: Any  # the student's ChunkConfig
    calls: int  # executor calls per segment
    frame_every: int  # calls per new frame (the table top's 5 control steps of a tick share one)


@struct.dataclass
class TeacherState:
    expert: Any
    student: Any
    drive: jnp.ndarray  # [B] bool: the expert drives this instance
    count: jnp.ndarray  # [] int32 calls recorded in this segment
    images: dict  # {camera: [B, F, H, W, 3] uint8}
    state: jnp.ndarray  # [B, F, S]
    tokens: jnp.ndarray  # [B, L]
    labels: jnp.ndarray  # [B, calls] int32 (discrete) or [B, calls, D] float32
    stopped: jnp.ndarray  # [B]: the driver's (what the harness is told)
    failed: jnp.ndarray
    fault: jnp.ndarray


class Teacher:
    def __init__(self, expert, student, calls: int, frame_every: int = 1):
        self.expert, self.student = expert, student
        self.world, self.vision, self.module = student.world, student.vision, student.module
        self.name = f"teacher({expert.name}->{student.name})"
        self.config = TeacherConfig(f"{type(expert).__module__}:{type(expert).__qualname__}:{expert.config}",
                                    student.config, calls, frame_every)
        self.frames_per_segment = calls // frame_every

    @property
    def params(self):
        return self.student.params

    @params.setter
    def params(self, value):
        self.student = copy.copy(self.student)
        self.student.params = value

    @property
    def fault_reason(self):
        return self.student.fault_reason

    def encode(self, text: str) -> dict:
        return {**{f"expert/{k}": v for k, v in self.expert.encode(text).items()}, **self.student.encode(text)}

    def init(self, batch: int, seed) -> TeacherState:
        io, v = self.student.io, self.vision
        F = self.frames_per_segment
        labels = (jnp.zeros((batch, self.config.calls), jnp.int32) if io.discrete else
                  jnp.zeros((batch, self.config.calls, io.action_dim), jnp.float32))
        z = lambda: jnp.zeros((batch,), bool)  # noqa: E731 - distinct buffers: the MJX segment donates its state
        return TeacherState(self.expert.init(batch, seed), self.student.init(batch, seed), jnp.ones((batch,), bool),
                            jnp.zeros((), jnp.int32),
                            {c: jnp.zeros((batch, F, v.height, v.width, 3), jnp.uint8) for c in v.cameras},
                            jnp.zeros((batch, F, io.state_dim), jnp.float32),
                            jnp.zeros((batch, len(self.student.encode("")["tokens"])), jnp.int32), labels, z(), z(), z())

    def act(self, s: TeacherState, frames: Frames, query: dict, context: Context, tick=0):
        q_expert = {k.removeprefix("expert/"): v for k, v in query.items() if k.startswith("expert/")}
        ex_state, ex_action = self.expert.act(s.expert, frames, q_expert, context, tick)
        st_state, st_action = self.student.act(s.student, frames, {"tokens": query["tokens"]}, context, tick)
        drive = s.drive
        pick = drive if ex_action.ndim == 1 else drive[:, None]
        action = jnp.where(pick, ex_action.astype(st_action.dtype), st_action)
        i = jnp.minimum(s.count, self.config.calls - 1)
        slot = jnp.minimum(i // self.config.frame_every, self.frames_per_segment - 1)
        new = (i % self.config.frame_every) == 0
        images = {c: s.images[c].at[:, slot].set(jnp.where(new, frames.images[c], s.images[c][:, slot]))
                  for c in s.images}
        state = s.state.at[:, slot].set(jnp.where(new, jnp.asarray(frames.proprio, jnp.float32), s.state[:, slot]))
        labels = s.labels.at[:, i].set(ex_action.astype(s.labels.dtype))

        def who(a, b):
            return jnp.where(drive, a, b)
        fault = s.fault | who(getattr(ex_state, "fault", jnp.zeros_like(drive)), st_state.fault)
        return s.replace(expert=ex_state, student=st_state, count=s.count + 1, images=images, state=state,
                         tokens=query["tokens"], labels=labels, stopped=who(ex_state.stopped, st_state.stopped),
                         failed=who(getattr(ex_state, "failed", st_state.failed), st_state.failed),
                         fault=fault), action


def drained(s: TeacherState) -> TeacherState:
    """The state with the segment's records taken: the count starts again."""
    return s.replace(count=jnp.zeros_like(s.count))
