"""Harness layer: the editable coordination policy between the reasoner and the VLA.

    from harness import API_VERSION, Handoff, ReasonerError

Nothing in this package imports JAX: harness code runs at decision boundaries, in Python, often in a
sandboxed worker process. The sandbox is ``harness.sandbox``; reasoner backends are under
``harness.reasoners``.
"""

from harness.api import API_VERSION, Frame, Handoff, Observation, Reasoner, ReasonerError, Task

__all__ = ["API_VERSION", "Frame", "Handoff", "Observation", "Reasoner", "ReasonerError", "Task"]
