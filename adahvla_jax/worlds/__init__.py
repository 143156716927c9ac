"""Worlds: everything the engine, the evaluator and adapt need to know about one robot and its suites.

A world is one spec registered here; the spec names the parts by "module:attr" (imported when first
used), so no code outside a world's own modules ever tests a suite name:

    register_world(World(name="my-world", suites={"my-suite": "my_pkg.suite:load"},
                         program="my_pkg.program:MyWorld", default_executor="my-vla", ...))

The built-in worlds are ``navigation`` (Go2, navila-lh) and ``tabletop`` (Panda, arena-lh-l1/l2).
A world's *program* is the class the engine drives: built from (suite, env config, instances,
executor), it owns the batch, its segment between boundaries, what a harness observes and what a
privileged reasoner may know, and the episode metrics (see ``adahvla_jax.engine``). A program that
names its per-row host attributes (``PER_ROW``) lets a child fork from its parent's row on the C
engine (``adahvla_jax.follow``); one that does not has every child rolled out in full.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

REVISIONS = Path(__file__).resolve().parents[2] / "harness" / "revisions"
ORACLE = "oracle"  # the name of a world's privileged reasoner (reads ground truth): ceilings only


def suite_max_decisions(suite: dict) -> int:
    """The decision cap a suite states (``max_decisions``): the default of World.max_decisions."""
    return suite["max_decisions"]


@dataclass(frozen=True)
class World:
    name: str
    suites: dict  # suite name -> "module:attr" of a loader () -> suite dict
    program: str  # "module:attr" of the world program class (see module docstring)
    default_executor: str
    harnesses: dict  # "initial", "single-vla" -> path of a harness revision file
    reasoners: dict  # reasoner name -> "module:attr" of a factory (HarnessConfig, seed, api_key) -> backend;
    # ORACLE, where given, is the privileged one that the reports' ceiling rows use
    camera: tuple  # default (width, height) of the camera the executor sees
    metrics: tuple  # ((column title, results key, shown as percent), ...); the first is the success rate
    # decision cap of a suite; module-level functions only (a World travels to local processes by pickle)
    max_decisions: Callable[[dict], int] = suite_max_decisions
    executors: dict = field(default_factory=dict)  # executors this world provides: name -> "module:attr"
    executor_kwargs: str = ""  # "module:attr" (executor name, EvalConfig) -> kwargs for make_executor
    plot: str = ""  # "module:attr" (out folder, suite, results) -> None: the world's figure of a run
    compare_plot: str = ""  # "module:attr" (out folder, suite, instance ids, {label: run folder}) -> None
    prompts: str = ""  # folder of the reasoner prompts for this world (real VLM backends)
    agent_prompts: str = ""  # folder under adapt/prompts/ (or a path) of the adaptation agents' prompts ("": name)
    policy_io: str = ""  # "module:attr" of the executors.base.PolicyIO a v2 policy gets here ("": none)
    split_exact: bool = False  # C engine: rollouts come out the same in a batch split over processes
    # C engine: at most this many rollouts in one batch (each instance steps its own model copy, in
    # memory for the whole batch); 0: no limit
    max_batch: int = 0
    default_reasoner: str = "perceiving"  # the reasoner a run gets when it names none (a key of reasoners)
    # proprioception / executor-feedback keys a harness receives here: which mechanism units can act
    # (harness.mechanisms NEEDS); None: not declared, every unit is offered
    offers: tuple | None = None

    def metric_keys(self) -> tuple:
        """Outcome metric names summarised after success (results keys minus the success rate)."""
        return ("success",) + tuple(key for _, key, _ in self.metrics[1:])


_WORLDS: dict[str, World | str] = {
    "navigation": "adahvla_jax.worlds.navigation.spec:WORLD",
    "tabletop": "adahvla_jax.worlds.tabletop.spec:WORLD",
}


def load(target: str) -> Any:
    """The object named by "module:attr" (attr may be dotted)."""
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


def unknown(kind: str, name: str, known) -> ValueError:
    return ValueError(f"unknown {kind} {name!r}; known: {', '.join(sorted(known))}")


def register_world(world: World | str) -> None:
    """Add a world (a World, or "module:attr" of one); a later registration of a name replaces it."""
    if isinstance(world, str):
        world = load(world)
    _WORLDS[world.name] = world


def unregister_world(name: str) -> None:
    _WORLDS.pop(name, None)


def get_world(name: str) -> World:
    if name not in _WORLDS:
        raise unknown("world", name, _WORLDS)
    w = _WORLDS[name]
    if isinstance(w, str):
        w = _WORLDS[name] = load(w)
    return w


def worlds() -> list[World]:
    return [get_world(n) for n in list(_WORLDS)]


def world_of(suite_name: str) -> World:
    """The world whose spec lists this suite."""
    for w in worlds():
        if suite_name in w.suites:
            return w
    raise unknown("suite", suite_name, [s for w in worlds() for s in w.suites])


def load_suite(name: str) -> dict:
    """A suite by name, tagged with its world (``suite["world"]``) for the engine."""
    w = world_of(name)
    suite = load(w.suites[name])()
    return {**suite, "name": name, "world": w.name}


def with_camera(env_config, world: World):
    """The env config with the world's default camera resolution where it names none (0)."""
    from dataclasses import replace
    w, h = world.camera
    return replace(env_config, width=env_config.width or w, height=env_config.height or h)
