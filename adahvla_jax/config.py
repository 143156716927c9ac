"""The evaluation config: frozen, nested, hashable dataclasses, saved as JSON beside every result.

    EvalConfig(env=EnvConfig(suite="navila-lh"), executor=ExecutorConfig(), harness=HarnessConfig(),
               rollout=RolloutConfig(repeats=3))

Fields a world does not use are ignored by it (``body`` and ``locomotion`` are the navigation
world's); ``width``/``height`` 0 take the world's camera default.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field


@dataclass(frozen=True)
class EnvConfig:
    suite: str = "navila-lh"
    backend: str = "mujoco"  # mjx | mujoco
    width: int = 0  # camera resolution; 0 = the world's default
    height: int = 0
    nthread: int = 0  # C engine threads; 0 = one per core
    body: str = "base"  # navigation: base | go2
    locomotion: str = ""  # navigation, go2 body: "" = the body's default (executors.locomotion.for_body)


@dataclass(frozen=True)
class ExecutorConfig:
    name: str = ""  # "" = the world's default executor
    noise: float = 0.04
    checkpoint: str = ""  # given to the executor's factory as `checkpoint` (a learned head's weights)
    image_size: int = 0  # given to the factory as `image_size` (its cameras' N x N); 0: the executor's own


@dataclass(frozen=True)
class HarnessConfig:
    harness: str = "initial"
    ablate: tuple = ()  # runtime ablations: task_plan, buffer_reset, recover, completion; compact_context
    reasoner: str = ""  # "" = the world's default (perceiving in both built-in worlds); oracle = ceilings
    reasoner_error: float = 0.2  # oracle (privileged) reasoner only: error rate near a goal
    reasoner_skill: float = 0.8  # perceiving reasoner only: 1 = perceives perfectly what its frames show
    base_url: str = ""  # openai reasoner: the endpoint, the model, seconds per attempt, further attempts
    model: str = ""
    reasoner_timeout: float = 60.0
    reasoner_retries: int = 2


@dataclass(frozen=True)
class RolloutConfig:
    repeats: int = 3  # draws per seed: a repeat is as independent a draw as another seed (engine.Item)
    seed: int = 0
    seeds: tuple = ()  # several seeds in one batch (each at `repeats`); () = (seed,)
    max_decisions: int = 128
    max_seconds: float = 180.0
    decision_timeout_s: float = 10.0
    harness_memory_mb: int = 2048
    # calls one harness worker runs at once (its instances' decisions at a boundary overlap their
    # reasoner round trips); each call's state and answers are its own, so the results don't change
    harness_concurrency: int = 8
    # C engine: a batch split over this many local processes (1: one process; 0, the default: one
    # per core where the world's rollouts are known to come out the same split, World.split_exact,
    # else one; adahvla_jax.local_pool)
    local_processes: int = 0
    # at most this many rollouts in one batch; more run as parts one after another, each padded and
    # scored as a batch of its own (0: the world's limit on the C engine, World.max_batch)
    max_batch: int = 0
    sandbox: str = "auto"  # harness worker isolation: "auto" | "bwrap" | "weak" (harness.isolation)
    # the evidence files' frames: "raycast" (the boundary view) or "rendered" (lit RGB at the reasoner's
    # 320x240); "" = rendered where JAX has an accelerator, raycast on a CPU (engine.default_evidence_frames)
    evidence_frames: str = ""
    evidence: str = "frames"  # how much evidence is written: none | decisions | frames (adahvla_jax.evidence)
    # C engine: a child scored in the batch of its parent's rollout on the same draw follows that
    # rollout until it decides otherwise, then forks from its state (adahvla_jax.follow), and one
    # whose parent's rollout on the draw is recorded replays it as its shadow (attribution.recorded):
    # the same outcomes, less physics and fewer harness steps. False: every child is rolled out in
    # full beside a shadow stepped for it
    follow: bool = True
    # C engine, with evidence: each rollout's row of the batch recorded at every boundary beside its
    # evidence (rows/), so that a child scored in a later batch replays it up to its first divergence
    # (adahvla_jax.replay); about 0.5 kB a boundary. Adaptation records its adaptation rollouts
    record_rows: bool = False

    def draws(self) -> list[tuple[int, int]]:
        """Every rollout's (seed, repeat) per instance, in batch order."""
        return [(s, r) for s in (self.seeds or (self.seed,)) for r in range(self.repeats)]


@dataclass(frozen=True)
class EvalConfig:
    env: EnvConfig = field(default_factory=EnvConfig)
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)
    harness: HarnessConfig = field(default_factory=HarnessConfig)
    rollout: RolloutConfig = field(default_factory=RolloutConfig)
    split: str = "test"
    limit: int = 0  # only the first N instances of the split (0 = all)
    process: int = 0  # multi-host: this process takes items[process::processes]
    processes: int = 1


ABLATIONS = ("task_plan", "buffer_reset", "recover", "completion", "compact_context")


def harness_options(ablate) -> dict:
    """Task.options of the runtime ablations: each mechanism switched off, compact context on."""
    opts = {}
    for given in ablate:
        a = given.replace("-", "_").removeprefix("no_")
        if a not in ABLATIONS:
            raise ValueError(f"unknown ablation {given!r}; known: no-task-plan, no-buffer-reset, no-recover, "
                             f"no-completion, compact-context")
        opts[a] = a == "compact_context"
    return opts


def to_json(cfg) -> dict:
    def plain(x):
        if isinstance(x, dict):
            return {k: plain(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [plain(v) for v in x]
        return x
    return plain(asdict(cfg))
