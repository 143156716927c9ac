"""Evaluate harness revisions on a suite split, all instances x repeats in one batch (library API).

    from adahvla_jax import EvalConfig, evaluate
    results = evaluate(EvalConfig(env=EnvConfig(suite="navila-lh")), out=Path("runs/initial"))

    run = build_run(cfg)                                  # suite, world, executor, reasoner, once
    run.score({"c00": path0, "c01": path1}, outs)         # several revisions in ONE batch

Writes <out>/results.json (success_rate mean over repeats and its SD, the world's metrics,
per-repeat and per-instance outcomes, failure reasons, the resolved config), <out>/evidence/ (one
msgpack per rollout, aligned by request id R_i) and the world's plot. The command line is
``python -m adahvla_jax.evaluate`` (adahvla_jax.cli).
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from adahvla_jax.config import EvalConfig, harness_options, to_json
from adahvla_jax.worlds import World, load, load_suite, unknown, with_camera, world_of


@dataclass
class Run:
    """Everything one evaluation config resolves to, built once and reused for every batch."""

    config: EvalConfig
    world: World
    suite: dict
    executor: Any
    reasoner: Any

    def instance_ids(self) -> list[str]:
        return self.suite["splits"][self.config.split][: self.config.limit or None]

    def harness(self, name_or_path: str) -> Path:
        from adahvla_jax.registry import resolve_harness
        return resolve_harness(name_or_path, self.world)

    def score(self, candidates: dict, outs: dict | None = None, show_progress: bool = True,
              label: str = "", seeds: dict | None = None, reasoners: dict | None = None,
              repeats: dict | None = None, shadows: dict | None = None, instances: dict | None = None,
              shadow_records: dict | None = None, follow: dict | None = None) -> dict:
        """Score several harness revisions ({name: path}) in ONE batch; each gets its own results
        (and, where outs[name] is set, results.json + evidence/ there). ``seeds``, ``reasoners`` and
        ``repeats`` ({name: ...}) override the config's for some candidates, so that candidates of
        several adaptation restarts share a batch; a rollout does not depend on what shares it.
        ``shadows`` ({name: the parent's path}) steps each named candidate's parent beside it on the
        candidate's observations, and records where their decisions first differ in each outcome's
        ``divergence`` (adahvla_jax.attribution); ``shadow_records`` ({name: a run folder holding
        the parent's own rollouts}) replays those, where they are on the candidate's draws, instead
        of stepping the parent again (attribution.recorded). ``follow`` ({name: another candidate's
        name}) lets a candidate without a shadow follow the other's rollouts on the same draws
        (adahvla_jax.follow: the outcomes are the same, the physics only where they differ). ``instances`` ({name: ids}) scores a candidate
        on those instances of the split only (a race's stage). On the C engine a batch holds at most
        ``RolloutConfig.max_batch`` rollouts (default: the world's ``max_batch``; every instance steps its
        own model copy); a larger one runs as parts one after another."""
        from adahvla_jax.engine import Item, run_batch
        from adahvla_jax.evidence import EvidenceLog
        from adahvla_jax.heads import describe_executor
        from adahvla_jax.progress import bar
        from adahvla_jax.summary import summarize
        from harness.isolation import sandbox_info
        from harness.sandbox import revision_digest

        cfg, outs, seeds, reasoners, repeats = self.config, outs or {}, seeds or {}, reasoners or {}, repeats or {}
        shadows, instances, shadow_records = shadows or {}, instances or {}, shadow_records or {}
        reuse = cfg.rollout.follow and cfg.env.backend == "mujoco"  # the parent's own rollout (adahvla_jax.follow)
        from adahvla_jax.attribution import recorded_rollouts
        loaded: dict = {}  # (folder, digest) -> the parent's recorded rollouts: siblings share them
        by_id = {i["id"]: i for i in self.suite["instances"]}
        options = harness_options(cfg.harness.ablate)
        items, revisions, names, digests = [], {}, [], {}
        for name, path in candidates.items():
            digest = revision_digest(Path(path).read_text())
            revisions[digest], digests[name] = str(path), digest
            shadow, records = None, {}
            if name in shadows:
                shadow = revision_digest(Path(shadows[name]).read_text())
                revisions[shadow] = str(shadows[name])
                if name in shadow_records and reuse:
                    where = (str(shadow_records[name]), shadow)
                    records = loaded[where] = loaded.get(where) or recorded_rollouts(*where)
            for seed, r in candidate_rollout(cfg.rollout, name, seeds, repeats).draws():
                for iid in instances.get(name, self.instance_ids()):
                    rec = records.get((iid, seed, r))
                    items.append(Item(f"{name}/{digest[:12]}/{iid}/s{seed}/r{r}", digest, by_id[iid], r, options,
                                      seed, reasoners.get(name), shadow, shadow_record=rec,
                                      replay=recorded_rows(shadow_records.get(name), rec)))
                    names.append(name)
        if cfg.processes > 1:  # multi-host: each process runs its share on its own local devices
            items, names = items[cfg.process::cfg.processes], names[cfg.process::cfg.processes]
        elif reuse:  # children follow their parents' rollouts in the batch
            from adahvla_jax.follow import with_bases
            items, names = with_bases(items, names, {n: digests[o] for n, o in (follow or {}).items() if o in digests})
        from harness.call_log import attach_call_log
        calls = attach_call_log(self.reasoner, [outs.get(n) for n in candidates])  # LLM reasoners only
        dirs = [outs.get(n) for n in names]
        level = getattr(cfg.rollout, "evidence", "frames")
        logged = bool(dirs) and all(dirs) and level != "none"
        label = label or (next(iter(candidates)) if len(candidates) == 1 else f"{len(candidates)} candidates")
        t0, timing = time.perf_counter(), {}
        from adahvla_jax.local_pool import run_split
        backends = [self.reasoner, *reasoners.values()]
        from harness.reasoners.openai_compat import fatal_reasoner
        limit = (cfg.rollout.max_batch or self.world.max_batch) if cfg.env.backend == "mujoco" else 0
        size = limit or max(len(items), 1)
        outcomes, split = [], 1
        with bar(len(items), label, "rollout", show_progress) as b:
            for start in range(0, len(items), size):  # one batch, or memory-bounded parts one after another
                part, where = items[start:start + size], dirs[start:start + size]

                def progress(R, n_active, before=start + len(part)):  # rollouts ended so far; a dead reasoner stops the batch
                    b.to(before - n_active, boundary=R)
                    fatal = fatal_reasoner(*backends)
                    if fatal is not None:
                        raise fatal
                n, spent = local_shares(cfg, self.world, len(part), backends), {}
                if n > 1:
                    done, n = run_split(n, self.world, part, self.suite, cfg.env, self.executor, revisions, self.reasoner,
                                        cfg.rollout, where if logged else None, progress, spent)
                else:
                    done = run_batch(part, self.suite, cfg.env, self.executor, revisions, self.reasoner, cfg.rollout,
                                     EvidenceLog(where, part, level) if logged else None, progress, spent)
                outcomes, split = outcomes + done, max(split, n)
                timing.update({k: round(timing.get(k, 0.0) + v, 3) for k, v in spent.items()})
                b.to(start + len(part))  # the last rollouts end in the batch's finish, after the last boundary
        wall = time.perf_counter() - t0
        sandbox = sandbox_info() if cfg.rollout.sandbox == "auto" else {"mode": cfg.rollout.sandbox}
        from adahvla_jax.provenance import provenance
        made = provenance()
        timing["other (loop bookkeeping, summaries)"] = round(wall - sum(timing.values()), 3)
        out = {}
        for name in candidates:
            mine = [o for o, n in zip(outcomes, names) if n == name]
            own = replace(cfg, rollout=candidate_rollout(cfg.rollout, name, seeds, repeats))
            results = summarize(mine, own.rollout.repeats, self.world.metric_keys())
            results.update({"suite": self.suite["version"], "world": self.world.name, "split": cfg.split,
                            "harness": name, "harness_path": str(candidates[name]),
                            "harness_digest": digests[name], "wall_seconds": round(wall, 2), "timing": timing,
                            "batch": len(items), "config": to_json(own),
                            "executor": describe_executor(executor_name(cfg, self.world), self.executor)})
            results["sandbox"], results["local_processes"], results["provenance"] = sandbox, split, made
            if calls is not None:  # the batch's reasoner calls: every candidate in it shared them
                results["reasoner_calls"] = calls.summary()
            if outs.get(name):
                part = "results.json" if cfg.processes == 1 else f"results.p{cfg.process}.json"
                write_json(Path(outs[name]) / part, results)
            out[name] = results
        if cfg.processes > 1:
            out = _merge_processes(self, outs, out)
        return out


def recorded_rows(folder, record: dict | None) -> str | None:
    """The recorded rows of a parent's rollout in its run folder (adahvla_jax.replay), if written."""
    from adahvla_jax.replay import rows_file
    f = rows_file(Path(folder) / "evidence", record["key"]) if record else None
    return str(f) if f is not None and f.is_file() else None


def candidate_rollout(rollout, name: str, seeds: dict, repeats: dict):
    """The rollout config one candidate of a batch is scored at: its own seed (an adaptation
    restart's) and repeats where ``seeds`` / ``repeats`` name it."""
    if name in seeds:
        rollout = replace(rollout, seed=seeds[name], seeds=())
    return replace(rollout, repeats=repeats.get(name, rollout.repeats))


def build_run(cfg: EvalConfig, api_key: str | None = None, reasoner=None, prestart: bool = False) -> Run:
    """Resolve a config: its world, suite and split, executor and reasoner (errors name the input).
    ``prestart`` (the command lines): the local processes that a candidate's batch on the split is
    split over start now, with their imports, while the executor builds."""
    from adahvla_jax.engine import EVIDENCE_FRAMES, default_evidence_frames
    world = world_of(cfg.env.suite)
    if reasoner is None:
        reasoner = make_reasoner(cfg, world, api_key)
    from adahvla_jax.worlds.boundary_frames import wants_rendered_frames
    # a VLM that is sent rendered frames: the evidence holds those (what the report shows is what it saw)
    frames = cfg.rollout.evidence_frames or ("rendered" if wants_rendered_frames(reasoner) is not None
                                             else default_evidence_frames())
    if frames not in EVIDENCE_FRAMES:
        raise ValueError(f"unknown evidence frames {frames!r}; known: {', '.join(EVIDENCE_FRAMES)}")
    cfg = replace(cfg, env=with_camera(cfg.env, world), rollout=replace(cfg.rollout, evidence_frames=frames),
                  harness=replace(cfg.harness, reasoner=reasoner_name(cfg.harness.reasoner, world)))
    suite = load_suite(cfg.env.suite)
    if cfg.split not in suite["splits"]:
        raise ValueError(f"unknown split {cfg.split!r} of {cfg.env.suite}; known: {', '.join(suite['splits'])}")
    if cfg.rollout.repeats < 1:
        raise ValueError(f"repeats must be at least 1, got {cfg.rollout.repeats}")
    harness_options(cfg.harness.ablate)  # an unknown ablation fails here, before anything is built
    if prestart:
        from adahvla_jax.local_pool import prestart as start_local_processes
        per_candidate = len(suite["splits"][cfg.split][: cfg.limit or None]) * len(cfg.rollout.draws())
        start_local_processes(local_shares(cfg, world, per_candidate, [reasoner]))
    from adahvla_jax.heads import build_executor
    executor = build_executor(cfg, world, executor_name(cfg, world))
    return Run(cfg, world, suite, executor, reasoner)


def local_shares(cfg: EvalConfig, world: World, n_items: int, reasoners: list) -> int:
    """How many local processes a batch of n_items is split over (adahvla_jax.local_pool.shares):
    by default only in a world whose rollouts split exactly, and never with an LLM client."""
    from adahvla_jax.local_pool import shares
    want = cfg.rollout.local_processes or (0 if world.split_exact else 1)
    return shares(cfg.env.backend, n_items, want, offline=not any(hasattr(r, "call_log") for r in reasoners))


def executor_name(cfg: EvalConfig, world: World | None = None) -> str:
    return cfg.executor.name or (world or world_of(cfg.env.suite)).default_executor


DEPRECATED_REASONERS = {"grounded": "oracle"}  # old name -> new name: old command lines and run folders
_warned: set = set()


def reasoner_name(name: str, world: World) -> str:
    """The reasoner a config names, resolved: "" is the world's default; a deprecated name is its
    new one (one warning line per process)."""
    name = name or world.default_reasoner
    if name in DEPRECATED_REASONERS and name not in world.reasoners:
        new = DEPRECATED_REASONERS[name]
        if name not in _warned:
            _warned.add(name)
            print(f"warning: --reasoner {name} is deprecated; it is now called {new}", file=sys.stderr)
        name = new
    return name


def make_reasoner(cfg: EvalConfig, world: World | None = None, api_key: str | None = None, seed: int | None = None):
    """The reasoner backend named by cfg.harness.reasoner ("" = the world's default), as the world builds it."""
    world = world or world_of(cfg.env.suite)
    name = reasoner_name(cfg.harness.reasoner, world)
    if name not in world.reasoners:
        raise unknown(f"reasoner for the {world.name} world", name, world.reasoners)
    return load(world.reasoners[name])(cfg.harness, cfg.rollout.seed if seed is None else seed, api_key)


def evaluate(cfg: EvalConfig, out: Path | None = None, api_key: str | None = None,
             show_progress: bool = True, reasoner=None, prestart: bool = False) -> dict:
    """Evaluate cfg.harness.harness on cfg.split; writes results.json, evidence/ and a plot to out."""
    run = build_run(cfg, api_key, reasoner, prestart)
    name = cfg.harness.harness
    results = run.score({name: run.harness(name)}, {name: out}, show_progress=show_progress)[name]
    if out and cfg.process == 0 and run.world.plot:
        try:
            load(run.world.plot)(out, run.suite, results)
        except Exception as e:  # noqa: BLE001 - a plot must never lose the results
            print(f"warning: the {run.world.name} plot failed: {e}", file=sys.stderr)
    return results


def evaluate_candidates(cfg: EvalConfig, candidates: dict, outs: dict, api_key: str | None = None,
                        show_progress: bool = True, reasoner=None) -> dict:
    """Score several harness revisions ({name: path}) on cfg.split in ONE batch."""
    return build_run(cfg, api_key, reasoner).score(candidates, outs, show_progress)


def write_json(path: Path, doc: dict) -> None:
    """Atomically: a reader never sees half a file, and an interrupted write leaves the old one."""
    import os
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1))
    os.replace(tmp, path)


def _merge_processes(run: Run, outs: dict, out: dict) -> dict:
    """Multi-host: wait for every process, then process 0 merges their per-process results
    (the output folder must be shared between hosts)."""
    from jax.experimental import multihost_utils

    from adahvla_jax.engine import Outcome
    from adahvla_jax.summary import summarize
    cfg = run.config
    multihost_utils.sync_global_devices("adahvla-jax evaluate: results written")
    if cfg.process != 0:
        return out
    for name, folder in outs.items():
        if not folder:
            continue
        parts = [json.loads((Path(folder) / f"results.p{k}.json").read_text()) for k in range(cfg.processes)]
        outcomes = [Outcome(**o) for p in parts for o in p["per_instance"]]
        merged = {**parts[0], **summarize(outcomes, cfg.rollout.repeats, run.world.metric_keys()),
                  "processes": cfg.processes}
        write_json(Path(folder) / "results.json", merged)
        out[name] = merged
    return out
