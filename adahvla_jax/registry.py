"""Registries: suites, executors, harness revisions and reasoners by name, imported lazily.

    register_executor("my-vla", "my_pkg.heads:MyVLA")   # a JAX-ported VLA head, by "module:attr"

An unknown name raises an error that lists the known ones.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

_REVISIONS = Path(__file__).resolve().parent.parent / "harness" / "revisions"

SUITES: dict[str, str] = {"navila-lh": "envs_mjx.go2.suite:load",
                          "arena-lh-l1": "envs_mjx.panda.suite:load_l1",
                          "arena-lh-l2": "envs_mjx.panda.suite:load_l2"}
EXECUTORS: dict[str, str] = {"navila-procedural": "executors.navila_procedural:NavilaProcedural",
                             "arena-procedural-high": "executors.arena_procedural:high",
                             "arena-procedural-mid": "executors.arena_procedural:mid",
                             "arena-procedural-low": "executors.arena_procedural:low",
                             "arena-tiny-vla": "executors.vla.head:load"}
# Built-in harnesses per world: the suite's name prefix picks the table.
HARNESSES: dict[str, Path] = {"initial": _REVISIONS / "initial_nav.py",
                              "single-vla": _REVISIONS / "single_vla.py"}
ARM_HARNESSES: dict[str, Path] = {"initial": _REVISIONS / "initial_arm.py",
                                  "single-vla": _REVISIONS / "single_vla.py"}
DEFAULT_EXECUTOR = {"navila-lh": "navila-procedural", "arena-lh": "arena-procedural-high"}
REASONERS = ("grounded", "openai")


def _load(target: str) -> Any:
    module, _, attr = target.partition(":")
    if not attr:
        raise ValueError(f"{target!r} is not of the form 'module:attr'")
    try:
        obj = importlib.import_module(module)
    except ImportError as e:
        raise ImportError(f"cannot import {module!r} for {target!r}: {e}") from e
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


def _unknown(kind: str, name: str, known) -> ValueError:
    return ValueError(f"unknown {kind} {name!r}; known: {', '.join(sorted(known))}")


def register_suite(name: str, target: str) -> None:
    SUITES[name] = target


def register_executor(name: str, target: str) -> None:
    """Make an executor available by name; target is "module:attr" of a class or factory."""
    EXECUTORS[name] = target


def load_suite(name: str) -> dict:
    if name not in SUITES:
        raise _unknown("suite", name, SUITES)
    return _load(SUITES[name])()


def make_executor(name: str, **kwargs) -> Any:
    if name in EXECUTORS:
        return _load(EXECUTORS[name])(**kwargs)
    if ":" in name:  # an unregistered "module:attr" works too
        return _load(name)(**kwargs)
    raise _unknown("executor", name, EXECUTORS)


def is_arm_suite(suite_name: str) -> bool:
    return suite_name.startswith("arena-lh")


def default_executor(suite_name: str) -> str:
    return DEFAULT_EXECUTOR["arena-lh" if is_arm_suite(suite_name) else "navila-lh"]


def resolve_harness(name_or_path: str, suite_name: str = "navila-lh") -> Path:
    """A built-in harness by name (the suite's world's), or a harness revision file by path."""
    table = ARM_HARNESSES if is_arm_suite(suite_name) else HARNESSES
    if name_or_path in table:
        return table[name_or_path]
    p = Path(name_or_path)
    if p.suffix == ".py":
        if not p.exists():
            raise FileNotFoundError(f"harness file {p} does not exist")
        return p.resolve()
    raise _unknown("harness (or a path to a .py harness revision)", name_or_path, table)
