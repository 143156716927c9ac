"""Source and interface review of candidates: each compiles and keeps the harness interface, and a
smoke rollout passes in the sandboxed worker (time and memory limits, stripped environment, no
network). The smoke rollouts of a round's candidates, of every restart, run in one batch.
Ineligible candidates are recorded and never evaluated."""

from __future__ import annotations

import ast
from dataclasses import replace
from pathlib import Path

ELIGIBLE = "eligible: compiles, interface holds, smoke rollout passed in the sandbox"


def static_review(source: str, path: Path) -> str | None:
    """Why the source cannot be a harness revision, or None."""
    try:
        tree = ast.parse(source, filename=str(path))
    except SyntaxError as e:
        return f"does not compile: {e.msg} (line {e.lineno})"
    names = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    missing = {"reset", "step"} - names
    if missing:
        return f"interface broken: missing {', '.join(sorted(missing))}()"
    if "API_VERSION" not in source:
        return "interface broken: no API_VERSION"
    return None


def review_all(candidates: dict, eval_cfg, seeds: dict | None = None) -> dict:
    """{name: path} -> {name: (eligible, reason)}; one smoke batch for all that pass the static
    review (each on the first adaptation instance, three decisions, its restart's seed from ``seeds``).
    The smoke rollout judges nothing but that the revision runs, so whatever the run's reasoner it
    asks the error-free oracle: cheap, deterministic, no endpoint called."""
    from adahvla_jax.config import HarnessConfig
    from adahvla_jax.evaluate import build_run, make_reasoner
    out, smoke = {}, {}
    for name, path in candidates.items():
        why = static_review(Path(path).read_text(), path)
        if why:
            out[name] = (False, why)
        else:
            smoke[name] = path
    if smoke:
        cfg = replace(eval_cfg, split="adapt", limit=1, harness=HarnessConfig(reasoner="oracle", reasoner_error=0.0),
                      rollout=replace(eval_cfg.rollout, repeats=1, max_decisions=3, decision_timeout_s=5.0))
        run = build_run(cfg, reasoner=make_reasoner(cfg, seed=0))
        res = run.score(smoke, show_progress=False, seeds={k: v for k, v in (seeds or {}).items() if k in smoke})
        for name in smoke:
            o = res[name]["per_instance"][0]
            out[name] = (False, f"smoke rollout failed: {o['reason']}") if o["status"] == "failed" else (True, ELIGIBLE)
    return out


def review(path: Path, eval_cfg) -> tuple[bool, str]:
    """One candidate's review (see review_all)."""
    return review_all({"smoke": path}, eval_cfg)["smoke"]
