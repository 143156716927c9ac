"""Source and interface review of a candidate: it compiles, keeps the harness interface, and a
smoke rollout passes in the sandboxed worker (time and memory limits, stripped environment, no
network). Ineligible candidates are recorded and never evaluated."""

from __future__ import annotations

import ast
from dataclasses import replace
from pathlib import Path


def review(path: Path, eval_cfg) -> tuple[bool, str]:
    source = Path(path).read_text()
    try:
        tree = ast.parse(source, filename=str(path))
    except SyntaxError as e:
        return False, f"does not compile: {e.msg} (line {e.lineno})"
    names = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    missing = {"reset", "step"} - names
    if missing:
        return False, f"interface broken: missing {', '.join(sorted(missing))}()"
    if "API_VERSION" not in source:
        return False, "interface broken: no API_VERSION"
    from adahvla_jax.config import HarnessConfig
    from adahvla_jax.evaluate import build_run, make_reasoner
    from adahvla_jax.worlds import world_of
    smoke = replace(eval_cfg, split="adapt", limit=1, harness=HarnessConfig(reasoner_error=0.0),
                    rollout=replace(eval_cfg.rollout, repeats=1, max_decisions=3, decision_timeout_s=5.0))
    world = world_of(eval_cfg.env.suite)
    run = build_run(smoke, reasoner=make_reasoner(smoke, world, seed=0))
    out = [o for r in run.score({"smoke": Path(path)}, show_progress=False).values() for o in r["per_instance"]]
    if out[0]["status"] == "failed":
        return False, f"smoke rollout failed: {out[0]['reason']}"
    return True, "eligible: compiles, interface holds, smoke rollout passed in the sandbox"
