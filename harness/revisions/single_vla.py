"""Single VLA baseline: the whole instruction goes to the VLA once, and its stop ends the episode.

No plan, no progress tracking, no context control, no recovery, no completion check.
"""

from harness.api import API_VERSION, Handoff  # noqa: F401

API_VERSION = API_VERSION


def reset(task, reasoner):
    return {"instruction": task.instruction}


def step(state, obs, reasoner):
    stopped = bool(obs.executor_feedback.get("stopped"))
    return Handoff(query=state["instruction"], state=state, stop=stopped, vla_frames=8,
                   progress="complete" if stopped else "hold", evidence="the VLA's own stop")
