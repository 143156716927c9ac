"""Building the executor a run names, with what its world tells it, and recording what ran.

A factory (a registered name or an unregistered "module:attr", a class or a function) is called
with the world's keywords that its signature names (all of them where it takes ``**kw``):

- ``world``: the world's name ("navigation", "tabletop"); ``suite``: the suite's name;
- ``width``, ``height``: the camera resolution the executor's frames will have;
- ``config``: the world's executor config at that camera (navigation: NavilaConfig, table top:
  ArenaConfig; what executors.flax_head.FlaxHead / executors.flax_arm_head.FlaxArmHead take);
- ``checkpoint``: the ``--checkpoint`` path, only when one is given (a factory that names no
  ``checkpoint`` then gets an error).

A factory may also return a policy object (``infer(obs) -> {"actions": ...}``; executors.openpi):
one in openpi's own convention (per example, ``prompt`` a string, no ``tokenize``) is called on
the host; one with ``tokenize`` (interface v2) is traced. Either is wrapped for the world's
``policy_io``, its chunks executed with replanning (executors.chunked).

A learned head with ``check_load()`` (executors.flax_head, executors.flax_arm_head) is checked
here, before the first segment: its module initialised on dummy inputs of the declared shape, the
checkpoint's tree compared with it, one apply run (executors.weights.check_head).

Anything that goes wrong while loading is one error naming the executor (and the path, where one
is at fault): ValueError, FileNotFoundError or ImportError, what the CLI reports in a line.
"""

from __future__ import annotations

import inspect
from typing import Any

from adahvla_jax.worlds import World, load


def canonical(spec: str) -> str:
    """A "module:attr" that a registered name points to is that name (its world's hooks know it)."""
    from adahvla_jax.registry import known_executors
    if ":" in spec:
        for name, target in known_executors().items():
            if target == spec:
                return name
    return spec


def world_keywords(cfg, world: World, name: str) -> dict:
    kw = {"world": world.name, "suite": cfg.env.suite, "width": cfg.env.width, "height": cfg.env.height}
    if world.executor_kwargs:
        kw.update(load(world.executor_kwargs)(name, cfg))
    if cfg.executor.checkpoint:
        kw["checkpoint"] = cfg.executor.checkpoint
    if cfg.executor.image_size:
        kw["image_size"] = cfg.executor.image_size
    return kw


def accepted(factory, kwargs: dict) -> dict:
    """The keywords the factory's signature names (all of them where it takes **kw)."""
    try:
        params = inspect.signature(factory).parameters.values()
    except (TypeError, ValueError):  # no signature to read (a builtin): give it nothing extra
        return {}
    if any(p.kind is p.VAR_KEYWORD for p in params):
        return dict(kwargs)
    names = {p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
    return {k: v for k, v in kwargs.items() if k in names}


def build_executor(cfg, world: World, spec: str) -> Any:
    """The executor named by spec (registered name or module:attr), built for cfg's world and camera."""
    from adahvla_jax.registry import known_executors
    from adahvla_jax.worlds import unknown
    name = canonical(spec)
    known = known_executors()
    target = known.get(name, name)
    if ":" not in target:
        raise unknown("executor (or module:attr)", name, known)
    try:
        factory = load(target)
    except AttributeError as e:
        raise ImportError(f"executor {spec!r}: {target} names nothing importable: {e}") from None
    kwargs = world_keywords(cfg, world, name)
    given = accepted(factory, kwargs)
    for key in ("checkpoint", "image_size"):
        if key in kwargs and key not in given:
            raise ValueError(f"executor {spec!r}: --{key.replace('_', '-')} given, but its factory {target} "
                             f"takes no {key}")
    try:
        executor = factory(**given)
    except FileNotFoundError as e:
        raise FileNotFoundError(f"executor {spec!r}: {e}") from None
    except Exception as e:  # noqa: BLE001 - a user's factory may raise anything; say whose it was
        raise ValueError(f"executor {spec!r}: its factory {target} raised {type(e).__name__}: {e}") from None
    from executors.openpi import is_policy
    if is_policy(executor):
        executor = wrap_policy(executor, world, spec)
    check_executor(executor, spec, world, cfg)
    return executor


def wrap_policy(policy, world: World, spec: str):
    """An openpi-style policy object (``infer``, no ``act``) as the executor of this world."""
    from executors.openpi import openpi_executor
    if not world.policy_io:
        raise ValueError(f"executor {spec!r} is a policy object (infer -> actions), but the {world.name} world "
                         "declares no policy_io (executors.base.PolicyIO) to run it with")
    try:
        return openpi_executor(policy, load(world.policy_io), name=getattr(policy, "name", None) or spec)
    except ValueError as e:
        raise ValueError(f"executor {spec!r}: {e}") from None


def check_executor(executor, spec: str, world: World, cfg) -> None:
    """What a built executor must have, checked before any rollout."""
    missing = [m for m in ("name", "encode") if not hasattr(executor, m)]  # what the engine calls
    if missing:
        raise ValueError(f"executor {spec!r}: its factory returned a {type(executor).__name__} without "
                         f"{', '.join(missing)} (see executors.base.Executor)")
    made_for = getattr(executor, "world", None)
    if made_for is not None and made_for != world.name:
        raise ValueError(f"executor {spec!r} is a {made_for} executor; suite {cfg.env.suite} is of the "
                         f"{world.name} world")
    if callable(getattr(executor, "check_load", None)):
        try:
            executor.check_load()
        except ValueError as e:
            raise ValueError(f"executor {spec!r}: {e}") from None
    c = getattr(executor, "config", None)
    if hasattr(c, "width") and hasattr(c, "height") and (c.width, c.height) != (cfg.env.width, cfg.env.height):
        raise ValueError(f"executor {spec!r} was built for a {c.width}x{c.height} camera, but the world's camera "
                         f"is {cfg.env.width}x{cfg.env.height}: let its factory take `config` (or width and "
                         f"height) and build the executor with it (adahvla_jax.heads)")


def describe_executor(spec: str, executor) -> dict:
    """What results.json records of the executor: spec, name, its own describe(), weights' digest."""
    from executors.weights import params_digest
    cls = type(executor)
    record = {"spec": spec, "name": executor.name, "class": f"{cls.__module__}:{cls.__qualname__}"}
    if hasattr(executor, "describe"):
        record.update(executor.describe())
    params = getattr(executor, "params", None)
    if params is not None:
        record["digest"] = params_digest(params)
    return record
