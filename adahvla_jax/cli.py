"""``python -m adahvla_jax.evaluate``: argument parsing over the library API (adahvla_jax.evaluate).

    python -m adahvla_jax.evaluate --suite navila-lh --split test --harness initial --repeats 3 --out runs/initial
    python -m adahvla_jax.evaluate --suite navila-lh --split adapt --harness path/to/my_harness.py --backend mjx
    python -m adahvla_jax.evaluate --suite arena-lh-l1 --executor arena-procedural-low --harness single-vla

Writes <out>/results.json (success rate mean over repeats and its SD, the world's metrics,
per-repeat and per-instance outcomes, failure reasons, the resolved config), <out>/evidence/ (one
msgpack per rollout, aligned by request id R_i) and the world's plot (navigation: trajectories.png).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from adahvla_jax.interrupt import catch as catch_interrupt, check as check_interrupt
from envs_mjx.jax_setup import add_cache_option  # noqa: F401 - adapt.cli's too


def positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {v}")
    return v


def parse_camera(text: str) -> tuple[int, int]:
    """'WxH' -> (W, H); '' -> (0, 0), the world's default."""
    if not text:
        return 0, 0
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--camera must look like 40x30, got {text!r}") from None
    if w < 1 or h < 1:
        raise argparse.ArgumentTypeError(f"--camera needs a positive width and height, got {text!r}")
    return w, h


def parse_seeds(text: str) -> tuple:
    """``0,1,2`` or ``0-2`` (or a mix): distinct seeds in the order given."""
    out = []
    try:
        for part in filter(None, (p.strip() for p in text.split(","))):
            lo, _, hi = part.partition("-") if not part.startswith("-") else (part, "", "")
            out += list(range(int(lo), int(hi) + 1)) if hi else [int(lo)]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seeds takes integers like 0,1,2 or 0-2, got {text!r}") from None
    if not out or len(set(out)) != len(out):
        raise argparse.ArgumentTypeError(f"--seeds needs distinct seeds, got {text!r}")
    return tuple(out)


def check_out(out) -> Path | None:
    """The output folder as a Path, checked before any rollout runs: one line naming the bad input
    for an empty name, a file, a folder under a file, or one we cannot write to."""
    from adahvla_jax.outdir import check_out_dir
    if out is None:
        return None
    out = check_out_dir(out)
    probe = out if out.exists() else next((p for p in out.parents if p.exists()), Path("."))
    if not os.access(probe, os.W_OK):
        raise ValueError(f"--out {out}: {probe} is not writable")
    return out


def build_parser() -> argparse.ArgumentParser:
    from adahvla_jax.worlds import worlds
    suites = ", ".join(s for w in worlds() for s in w.suites)
    ap = argparse.ArgumentParser(prog="python -m adahvla_jax.evaluate", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", default="navila-lh", help=f"suite name ({suites}; default navila-lh)")
    ap.add_argument("--world", action="append", default=[], metavar="MODULE:ATTR",
                    help="register your own world spec (an adahvla_jax.worlds.World) first; repeatable")
    ap.add_argument("--split", default="test", help="a split of the suite: adapt (the adaptation loop's; navila-lh v3: 24 instances), dev (for tuning) or test (40, final tables)")
    ap.add_argument("--harness", default="initial",
                    help="initial, single-vla, or a path to a harness revision .py file")
    ap.add_argument("--ablate", default="", help="comma list of runtime ablations: no-task-plan, "
                    "no-buffer-reset, no-recover, no-completion, compact-context")
    ap.add_argument("--repeats", type=positive_int, default=3,
                    help="draws per instance and seed: each repeat is an independent draw of the reasoner's "
                         "misjudgements, executor and physics noise (default 3)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--seeds", type=parse_seeds, default=(), metavar="S,S,...",
                    help="several seeds in one batch, each at --repeats (e.g. 0,1,2 or 0-2); overrides --seed")
    ap.add_argument("--body", choices=("base", "go2"), default="base",
                    help="navigation: base, the trunk on planar joints (fast); go2, the legged Menagerie Go2")
    ap.add_argument("--locomotion", default="",
                    help="go2 body: go2-ppo (default, the shipped learned policy), go2-stance (stands "
                         "still; throughput only) or a path to a trained policy .msgpack")
    ap.add_argument("--backend", choices=("mjx", "mujoco"), default=None,
                    help="physics engine (default: mjx on an accelerator, mujoco on a CPU)")
    ap.add_argument("--executor", default="", help="registered executor name or module:attr (default: the "
                    "world's: navila-procedural for navila-lh, arena-procedural-high for arena-lh-*)")
    ap.add_argument("--checkpoint", default="", help="weights for the executor: passed to its factory as "
                    "`checkpoint` (a learned head's orbax folder; README, \"Plug a head\")")
    ap.add_argument("--image-size", type=positive_int, default=0, metavar="N",
                    help="render the executor's cameras at N x N (passed to its factory as `image_size`; "
                         "the pixel heads resize the frames to the input they were trained at inside the "
                         "segment, as a ported VLA's preprocessing does; default: the executor's own size)")
    add_reasoner_options(ap)
    ap.add_argument("--base-url", default="", help="OpenAI-compatible endpoint (with --reasoner openai)")
    ap.add_argument("--model", default="", help="model name at --base-url")
    ap.add_argument("--api-key-env", default="OPENAI_API_KEY", help="environment variable holding the key")
    ap.add_argument("--reasoner-timeout", type=float, default=60.0, help="seconds per reasoner HTTP attempt")
    ap.add_argument("--reasoner-retries", type=int, default=2, help="further attempts after a failed one "
                    "(none after HTTP 400/401/403/404)")
    add_spend_option(ap)
    ap.add_argument("--limit", type=int, default=0, help="only the first N instances of the split")
    ap.add_argument("--max-decisions", type=positive_int, default=128, help="cap on decisions per episode")
    ap.add_argument("--camera", type=parse_camera, default=(0, 0),
                    help="camera resolution WxH (default: the world's, 40x30 navigation, 64x48 table top)")
    ap.add_argument("--decision-timeout", type=float, default=10.0, help="harness seconds per decision")
    ap.add_argument("--sandbox", choices=("auto", "bwrap", "weak"), default="auto",
                    help="harness worker isolation: bwrap where it can start (auto), bwrap or fail, or the "
                         "weaker in-process limits (README: Write a harness revision)")
    ap.add_argument("--out", default=None, help="output folder (results.json, evidence/)")
    ap.add_argument("--coordinator", default=None, help="multi-host: coordinator address host:port")
    ap.add_argument("--num-processes", type=int, default=None, help="multi-host: number of processes")
    ap.add_argument("--process-id", type=int, default=None, help="multi-host: this process's index")
    add_cache_option(ap)
    add_processes_option(ap)
    add_evidence_frames_option(ap)
    ap.add_argument("--no-progress", action="store_true")
    return ap


def add_processes_option(ap) -> None:
    ap.add_argument("--local-processes", type=int, default=0, metavar="N",
                    help="C engine: split each large batch over N processes of this machine (1: one process; "
                         "default 0: one per core, at most 8, in a world whose rollouts come out the same split "
                         "(navigation), else one; the table top's differ in the last digits when split)")
    ap.add_argument("--max-batch", type=int, default=0, metavar="N",
                    help="C engine: at most N rollouts in one batch, more run as parts one after another (each "
                         "instance steps its own copy of the scene's model: a table-top copy is about 40 MB); default "
                         "0: the world's limit (table top 256, navigation none)")


def add_evidence_frames_option(ap, levels=("none", "decisions", "frames")) -> None:
    ap.add_argument("--evidence", choices=levels, default="frames",
                    help="how much per-rollout evidence to write (adahvla_jax.evidence): frames (default: every "
                         "decision with its frame, a repeated frame stored once; ~50-100 kB a rollout on a CPU), "
                         "decisions (no frames: about a third of that)" + (", none" if "none" in levels else ""))
    ap.add_argument("--evidence-frames", choices=("raycast", "rendered"), default="",
                    help="the evidence files' (and report.html's) frames: the low-resolution ray-cast boundary view, "
                         "or lit RGB from the renderer at the reasoner's 320x240 (default: rendered where JAX has "
                         "an accelerator, raycast on a CPU, where a frame costs 0.2-0.4 s)")


def add_spend_option(ap) -> None:
    ap.add_argument("--max-tokens-total", type=int, default=2_000_000, metavar="N",
                    help="one spend cap over every LLM/VLM call of the run, the reasoner's and the adaptation "
                         "agents' together, checked before each call (default 2000000; 0: no cap). The reasoner "
                         "reaching it stops the run with one line; an agent reaching it abstains")


def spend_budget(args):
    """The run's one TokenBudget (harness.llm), from --max-tokens-total."""
    from harness.llm import TokenBudget
    return TokenBudget(args.max_tokens_total or None)


def fatal_line(e) -> str:
    """A dead reasoner's one line (exit 2)."""
    return f"error: {e}"


def add_reasoner_options(ap) -> None:
    ap.add_argument("--reasoner", default="",
                    help="perceiving (the default: the offline stand-in for a VLM; judges only the frames the "
                         "harness sends and what the harness itself receives), oracle (offline, PRIVILEGED: "
                         "reads true poses and the instance record; for ceilings only; 'grounded' is its "
                         "deprecated old name) or openai (a real VLM)")
    ap.add_argument("--reasoner-error", type=float, default=0.2,
                    help="oracle only: the oracle's error rate near a goal (0: the error-free ceiling); "
                         "ignored by the other reasoners")
    ap.add_argument("--reasoner-skill", type=float, default=0.8,
                    help="perceiving only: its perceptual skill (0..1; 1: no misjudged views)")


def config_from_args(args, process: int = 0, processes: int = 1):
    from adahvla_jax.config import EnvConfig, EvalConfig, ExecutorConfig, HarnessConfig, RolloutConfig
    from envs_mjx.physics import default_backend
    w, h = args.camera
    return EvalConfig(
        env=EnvConfig(suite=args.suite, body=args.body, backend=args.backend or default_backend(),
                      width=w, height=h, locomotion=args.locomotion),
        executor=ExecutorConfig(name=args.executor, checkpoint=args.checkpoint, image_size=args.image_size),
        harness=HarnessConfig(harness=args.harness, ablate=tuple(a for a in args.ablate.split(",") if a),
                              reasoner=args.reasoner, reasoner_error=args.reasoner_error,
                              reasoner_skill=args.reasoner_skill, base_url=args.base_url, model=args.model,
                              reasoner_timeout=args.reasoner_timeout, reasoner_retries=args.reasoner_retries),
        rollout=RolloutConfig(repeats=args.repeats, seed=args.seeds[0] if args.seeds else args.seed, seeds=args.seeds,
                              decision_timeout_s=args.decision_timeout,
                              max_decisions=args.max_decisions, sandbox=args.sandbox,
                              local_processes=args.local_processes, max_batch=args.max_batch, evidence_frames=args.evidence_frames,
                              evidence=args.evidence),
        split=args.split, limit=args.limit, process=process, processes=processes)


def register_worlds(specs) -> None:
    from adahvla_jax.worlds import register_world
    for spec in specs:
        register_world(spec)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    catch_interrupt()
    try:
        rc = _main(args)
        check_interrupt()  # one that was raised where it was dropped: the work did not stop, but it was asked to
        return rc
    except KeyboardInterrupt:  # also during start-up (imports, JAX), before anything is written
        print(f"\ninterrupted: nothing of this evaluation was kept{f' in {args.out}' if args.out else ''}; "
              "run the same command again to start it over", file=sys.stderr)
        return 130


def _main(args) -> int:
    from envs_mjx.jax_setup import compilation_cache, prepare_jax
    prepare_jax()
    compilation_cache(args.jax_cache)
    from adahvla_jax.evaluate import evaluate, make_reasoner
    from adahvla_jax.sharding import initialize_distributed
    from adahvla_jax.summary import print_table
    from harness.api import ReasonerFatal
    from harness.llm import share_budget
    try:
        register_worlds(args.world)
        args.out = check_out(args.out)
        process, processes = initialize_distributed(args.coordinator, args.num_processes, args.process_id)
        cfg = config_from_args(args, process, processes)
        reasoner = make_reasoner(cfg, api_key=os.environ.get(args.api_key_env))
        share_budget(spend_budget(args), reasoner)
        results = evaluate(cfg, args.out, show_progress=not args.no_progress, reasoner=reasoner,
                           prestart=True)
    except (ValueError, FileNotFoundError, ImportError, AttributeError, ReasonerFatal) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print_table(results)
    if args.out:
        print(f"results: {args.out / 'results.json'}")
    return 0
