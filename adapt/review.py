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
    from adahvla_jax import registry
    from adahvla_jax.engine import Item, run_batch
    from adahvla_jax.evaluate import HarnessConfig, _executor_kwargs, executor_name, make_reasoner
    from harness.sandbox import revision_digest
    suite = registry.load_suite(eval_cfg.env.suite)
    inst = next(i for i in suite["instances"] if i["id"] == suite["splits"]["adapt"][0])
    digest = revision_digest(source)
    ex = registry.make_executor(executor_name(eval_cfg), **_executor_kwargs(eval_cfg))
    out = run_batch([Item(f"smoke/{digest[:12]}", digest, inst, 0)], suite, eval_cfg.env, ex,
                    {digest: str(path)}, make_reasoner(HarnessConfig(reasoner_error=0.0), 0, None, eval_cfg.env.suite),
                    replace(eval_cfg.rollout, max_decisions=3, decision_timeout_s=5.0))
    if out[0].status == "failed":
        return False, f"smoke rollout failed: {out[0].reason}"
    return True, "eligible: compiles, interface holds, smoke rollout passed in the sandbox"
