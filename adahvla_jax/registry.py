"""Registries: executors and harness revisions by name, imported lazily (worlds: adahvla_jax.worlds).

    register_executor("my-vla", "my_pkg.heads:MyVLA")   # a JAX-ported VLA head, by "module:attr"

Every world's own executors are known by name too. An unknown name raises an error that lists the
known ones.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from adahvla_jax.worlds import World, load, unknown, worlds

EXECUTORS: dict[str, str] = {  # user registrations; the worlds' own executors are looked up there
    "openpi-remote": "executors.openpi_remote:make",  # any world: a policy served over openpi's protocol
}


def register_executor(name: str, target: str) -> None:
    """Make an executor available by name; target is "module:attr" of a class or factory."""
    EXECUTORS[name] = target


def known_executors() -> dict[str, str]:
    out = {}
    for w in worlds():
        out.update(w.executors)
    return {**out, **EXECUTORS}


def make_executor(name: str, **kwargs) -> Any:
    known = known_executors()
    if name in known:
        return load(known[name])(**kwargs)
    if ":" in name:  # an unregistered "module:attr" works too
        return load(name)(**kwargs)
    raise unknown("executor (or module:attr)", name, known)


def resolve_harness(name_or_path: str, world: World) -> Path:
    """A built-in harness of the world by name, or a harness revision file by path."""
    if name_or_path in world.harnesses:
        return Path(world.harnesses[name_or_path])
    p = Path(name_or_path)
    if p.is_dir():
        raise ValueError(f"--harness {p} is a folder; give a harness revision .py file or one of: "
                         f"{', '.join(sorted(world.harnesses))}")
    if p.suffix == ".py":
        if not p.is_file():
            raise FileNotFoundError(f"harness file {p} does not exist")
        return p.resolve()
    raise unknown("harness (or a path to a .py harness revision)", name_or_path, world.harnesses)
