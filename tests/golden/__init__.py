"""Golden outcomes: per world, a small pinned evaluation whose instance-by-instance outcomes and
decision counts are stored here (``<name>.json``) and checked by tests/adahvla_jax/test_golden.py.

A behaviour change that moves any outcome fails that test. When the change is deliberate, re-pin
and commit the new files with the change that explains them:

    python -m tests.golden            # every pinned evaluation
    python -m tests.golden navigation # one
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
# name -> (suite, split, instances, seeds, repeats, decision cap): a few dev instances, two draws
PINNED = {
    "navigation": ("navila-lh", "dev", 4, (0, 1), 1, 24),
    "tabletop": ("arena-lh-l1", "dev", 2, (0, 1), 1, 40),
    "fake": ("fake-lh", "adapt", 4, (0, 1), 1, 12),
}


def outcomes(name: str) -> list[dict]:
    """The pinned evaluation's outcomes, as stored: one line per rollout."""
    from adahvla_jax.config import EnvConfig, EvalConfig, RolloutConfig
    from adahvla_jax.evaluate import evaluate
    from envs_mjx.physics import default_backend
    suite, split, limit, seeds, repeats, cap = PINNED[name]
    cfg = EvalConfig(env=EnvConfig(suite=suite, backend=default_backend()), split=split, limit=limit,
                     rollout=RolloutConfig(seed=seeds[0], seeds=seeds, repeats=repeats, max_decisions=cap,
                                           local_processes=1))
    res = evaluate(cfg, show_progress=False)
    return [{"instance": o["instance_id"], "seed": o["seed"], "repeat": o["repeat"], "status": o["status"],
             "success": bool(o["metrics"].get("success")), "decisions": o["decisions"],
             "goals_reached": o["goals_reached"]} for o in res["per_instance"]]


def path(name: str) -> Path:
    return HERE / f"{name}.json"


def main(argv: list[str]) -> int:
    import tests.conftest  # noqa: F401 - the same set-up as the tests (fake world, no compile cache)
    for name in argv or list(PINNED):
        rows = outcomes(name)
        path(name).write_text(json.dumps(rows, indent=0) + "\n")
        print(f"pinned {name}: {len(rows)} rollouts, {sum(r['success'] for r in rows)} successes -> {path(name)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
