"""The table-top world's spec: what the engine, the evaluator and adapt use of it."""

from __future__ import annotations

from adahvla_jax.worlds import REVISIONS, World
from adahvla_jax.worlds.navigation import spec as _navigation


def oracle(cfg, seed: int, api_key):
    from harness.reasoners.oracle_arm import OracleArmReasoner
    return OracleArmReasoner(error_rate=cfg.reasoner_error, seed=seed)


def openai(cfg, seed: int, api_key):
    return _navigation.openai(cfg, seed, api_key, prompts="tabletop")


def perceiving(cfg, seed: int, api_key):
    from harness.reasoners.perceiving_arm import PerceivingArmReasoner
    return PerceivingArmReasoner(skill=cfg.reasoner_skill, seed=seed)


def executor_kwargs(name: str, cfg) -> dict:
    """The executor config at the world's camera: a stand-in's own level; the tiny VLA head and any
    plugged table-top head (executors.flax_arm_head.FlaxArmHead) run the high level's skill program."""
    from dataclasses import replace
    from executors.arena_procedural import LEVELS
    level = name.removeprefix("arena-procedural-")
    return {"config": replace(LEVELS[level if level in LEVELS else "high"], width=cfg.env.width,
                              height=cfg.env.height)}


def max_decisions(suite: dict) -> int:
    from envs_mjx.panda import constants as C
    return suite["max_steps"] // C.DECISION_STEPS


WORLD = World(
    name="tabletop",
    suites={"arena-lh-l1": "envs_mjx.panda.suite:load_l1", "arena-lh-l2": "envs_mjx.panda.suite:load_l2"},
    program="adahvla_jax.worlds.tabletop.program:ArmWorld",
    default_executor="arena-procedural-high",
    executors={"arena-procedural-high": "executors.arena_procedural:high",
               "arena-procedural-mid": "executors.arena_procedural:mid",
               "arena-procedural-low": "executors.arena_procedural:low",
               "arena-tiny-vla": "executors.vla.head:load",
               "arena-tiny-pixels": "executors.vla.pixels:arena"},
    harnesses={"initial": REVISIONS / "initial_arm.py", "single-vla": REVISIONS / "single_vla.py"},
    reasoners={"perceiving": f"{__name__}:perceiving", "oracle": f"{__name__}:oracle",
               "openai": f"{__name__}:openai"},
    default_reasoner="perceiving",
    camera=(64, 48),
    max_batch=256,  # a Panda scene's model is 40 MB (meshes, their BVH, textures): 256 copies, 11 GB
    metrics=(("SR (%)", "success_rate", True), ("GC (%)", "goal_condition", True),
             ("stages (%)", "stage_fraction", True), ("declared (%)", "declared_complete", True),
             ("EE path (m)", "path_length", False)),
    max_decisions=max_decisions,
    executor_kwargs=f"{__name__}:executor_kwargs",
    prompts="tabletop",
    agent_prompts="tabletop",
    offers=("ee", "gripper", "stopped", "failed", "skill", "holding"),
    policy_io="adahvla_jax.worlds.tabletop.segment:POLICY_IO",
)
