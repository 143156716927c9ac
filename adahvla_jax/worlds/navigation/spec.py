"""The navigation world's spec: what the engine, the evaluator and adapt use of it."""

from __future__ import annotations

from adahvla_jax.worlds import REVISIONS, World


def oracle(cfg, seed: int, api_key):
    from harness.reasoners.oracle import OracleReasoner
    return OracleReasoner(error_rate=cfg.reasoner_error, seed=seed)


def perceiving(cfg, seed: int, api_key):
    from harness.reasoners.perceiving import PerceivingReasoner
    return PerceivingReasoner(skill=cfg.reasoner_skill, seed=seed)


def openai(cfg, seed: int, api_key, prompts: str = "navigation"):
    from harness.reasoners.openai_compat import OpenAIReasoner
    if not cfg.base_url or not cfg.model:
        raise ValueError("--reasoner openai needs --base-url and --model")
    return OpenAIReasoner(cfg.base_url, cfg.model, api_key=api_key, timeout_s=cfg.reasoner_timeout,
                          retries=cfg.reasoner_retries, world=prompts)


def executor_kwargs(name: str, cfg) -> dict:
    """The executor config at the world's camera, for the stand-in and for any navigation head
    (executors.flax_head.FlaxHead); only the stand-in draws its random turns."""
    from executors.navila_procedural import NavilaConfig
    noise = cfg.executor.noise if name == "navila-procedural" else 0.0
    return {"config": NavilaConfig(width=cfg.env.width, height=cfg.env.height, noise=noise)}


def plot(out, suite: dict, results: dict) -> None:
    from adahvla_jax.worlds.navigation.plots import plot_trajectories
    ids = [o["instance_id"] for o in results["per_instance"] if o["repeat"] == 0]
    plot_trajectories(out, suite, ids[:6])


WORLD = World(
    name="navigation",
    suites={"navila-lh": "envs_mjx.go2.suite:load"},
    program="adahvla_jax.worlds.navigation.program:NavWorld",
    default_executor="navila-procedural",
    split_exact=True,  # checked on the base body: the navila-lh test split and a whole adapt run
    executors={"navila-procedural": "executors.navila_procedural:NavilaProcedural",
               "navila-tiny-pixels": "executors.vla.pixels:navila"},
    harnesses={"initial": REVISIONS / "initial_nav.py", "single-vla": REVISIONS / "single_vla.py"},
    reasoners={"perceiving": f"{__name__}:perceiving", "oracle": f"{__name__}:oracle",
               "openai": f"{__name__}:openai"},
    default_reasoner="perceiving",
    camera=(40, 30),
    metrics=(("SR (%)", "success_rate", True), ("SPL (%)", "spl", True), ("NE (m)", "navigation_error", False),
             ("OSR (%)", "oracle_success", True), ("PL (m)", "path_length", False)),
    executor_kwargs=f"{__name__}:executor_kwargs",
    plot=f"{__name__}:plot",
    compare_plot="adahvla_jax.worlds.navigation.plots:plot_trajectories",
    prompts="navigation",
    agent_prompts="navigation",
    offers=("odometry", "speed", "stopped", "last_action", "actions"),
    policy_io="adahvla_jax.worlds.navigation.segment:POLICY_IO",
)
