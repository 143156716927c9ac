"""Mechanism units: small harness behaviours that a harness revision composes, by the paper's
mechanism families (task plan, context and frame selection, progress monitoring, recovery,
completion). Several behaviours per family, useful, neutral and harmful alike: which helps is
for the adaptation to find out on the adaptation split, not for this library to presume.

A unit is a class with ``NAME`` ("family.behaviour"), ``FAMILY``, ``PARAMS`` (its tunable
parameters and their defaults), optional ``CHOICES`` (a string parameter's behaviours), ``NEEDS``
(the proprioception / executor-feedback keys it reads: without them it stays inert, which is how
a unit for one world is marked; the world spec's ``offers`` says what a world gives) and ``PLAN``
(it edits the base harness's plan: goals/index/query, as both initial harnesses keep them). It may
wrap the reasoner's asks (``ask``) and edit the base harness's Handoff (``after``), and it logs its
NAME in ``Handoff.mechanisms`` exactly where it changed a decision.

Why inlined, not imported: a revision runs in the bwrap sandbox, whose root holds only
``harness/__init__.py``, ``api.py`` and ``worker.py`` (harness/isolation.py), so ``harness.mechanisms``
cannot be imported there; and a revision must stay one file a person can read and run alone. So a
structural edit (adapt/structural.py) copies the composition block (core.py) and each unit's class
source into the revision file. This package is the units' home for documentation and tests.
"""

from __future__ import annotations

import inspect
from pathlib import Path

from harness.mechanisms import completion, context, progress, recovery, task_plan
from harness.mechanisms.core import _Unit

FAMILIES = ("task_plan", "context", "progress", "recovery", "completion")
_MODULES = (task_plan, context, progress, recovery, completion)


def _collect() -> dict:
    out = {}
    for m in _MODULES:
        for _, cls in inspect.getmembers(m, inspect.isclass):
            if issubclass(cls, _Unit) and cls.__module__ == m.__name__ and not cls.__name__.startswith("_"):
                out[cls.NAME] = cls
    return dict(sorted(out.items(), key=lambda kv: (FAMILIES.index(kv[1].FAMILY), kv[0])))


UNITS = _collect()  # name -> class, by family then name


def core_source() -> str:
    """The composition block (harness/mechanisms/core.py without its own imports of nothing)."""
    return (Path(__file__).parent / "core.py").read_text()


def unit_source(name: str) -> str:
    """The unit's class source, with the private base classes it extends (other than _Unit) first."""
    cls = UNITS[name]
    chain = [c for c in cls.__mro__[1:] if c is not _Unit and issubclass(c, _Unit)][::-1]
    return "".join(inspect.getsource(c) + "\n\n" for c in chain) + inspect.getsource(cls)


def describe() -> list[dict]:
    """The library as the LLM agents' prompts list it."""
    return [{"name": n, "family": c.FAMILY, "needs": list(c.NEEDS), "plan": c.PLAN, "addresses": list(c.ADDRESSES),
             "params": dict(c.PARAMS), "choices": {k: list(v) for k, v in getattr(c, "CHOICES", {}).items()},
             "doc": " ".join((c.__doc__ or "").split())} for n, c in UNITS.items()]
