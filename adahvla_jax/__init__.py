"""adahvla-jax: adaptive harnesses for long-horizon VLA execution, scored by a batched rollout evaluator.

    from adahvla_jax import EvalConfig, EnvConfig, evaluate, register_executor
    results = evaluate(EvalConfig(env=EnvConfig(suite="navila-lh")), out=Path("runs/initial"))

Worlds (``register_world``, ``World``) say what a suite runs in; ``build_run`` resolves a config once
and scores several harness revisions in one batch.
"""

from adahvla_jax.config import EnvConfig, EvalConfig, ExecutorConfig, HarnessConfig, RolloutConfig
from adahvla_jax.evaluate import Run, build_run, evaluate
from adahvla_jax.registry import make_executor, register_executor
from adahvla_jax.worlds import World, get_world, load_suite, register_world

__all__ = ["EnvConfig", "EvalConfig", "ExecutorConfig", "HarnessConfig", "RolloutConfig", "Run", "World",
           "build_run", "evaluate", "get_world", "load_suite", "make_executor", "register_executor",
           "register_world"]
