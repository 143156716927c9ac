"""Racing candidates on the adaptation pool (F-race style): rollouts go to contenders.

The pool (the suite's ``adapt`` split) is stored in a fixed shuffled order, so every prefix is a
balanced sample of it. Each round's children are scored on growing prefixes (``stages``, e.g. 24,
72, 240 instances, at ``AdaptConfig.repeats`` draws each), their parents on the same draws; after
each stage a child is compared with its parent on identical (instance, seed, repeat) draws
(adahvla_jax.stats), at level 1 - alpha / (number of stages) so that the looks together keep the
error rate (Bonferroni):

- ``worse``: the interval lies below 0 and the exact sign test over the instances where the two
  differ rejects "no difference" -- dropped;
- ``futile``: the interval cannot reach +``min_gain`` -- dropped; at the first stage (of several)
  only where the child acted (its decisions differed from its shadow parent's,
  adahvla_jax.attribution) in none of its rollouts (it is its parent so far) or in at least
  ``MIN_ACTED``. A child's gain shows only where it acts: a behaviour that acts in a quarter of
  the rollouts acts in about 6 of 24, where one lost rollout or none changed says nothing of its
  gain, so it gets the next stage (three times the rollouts) before futility is judged;
- ``better``: the interval lies above 0 and the sign test rejects -- promoted, raced no further;
- otherwise it goes on to the next stage; past the last, ``inconclusive``.

A child whose parent was not accepted (its race was not ``better``, or its assessment did not
support it; adapt.graph) is also compared, on the same draws, with its nearest accepted ancestor
(``ancestor`` in the stage's record): it is promoted only when it is better than both, else raced
on; it is accepted as the ancestor's improvement or not at all.

The acceptance rule is this statistical one: only a ``better`` child can be accepted (and its
assessment must attribute the gain to the family its hypothesis names: adapt.assess).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from adahvla_jax.stats import paired_difference, rows, sign_test

ALPHA = 0.05
MIN_ACTED = 12  # rollouts a child must have acted in before the first stage may call it futile


def stages(pool: int, wanted: tuple) -> list[int]:
    """The prefix sizes to race on: the wanted ones below the pool's size, and the pool itself."""
    out = sorted({min(n, pool) for n in wanted if n > 0} | ({pool} if not wanted else set()))
    return out or [pool]


def decide(parent: dict, child: dict, n_stages: int, last: bool, min_gain: float, acted: int | None = None,
           first: bool = False) -> dict:
    """A child's race decision after one stage, from {instance: {draw: success}} rows; ``acted``:
    in how many of the child's rollouts there it acted (None: unknown); ``first``: the first stage."""
    level = 1 - ALPHA / n_stages
    d = paired_difference(parent, child, level=level, what="the child and its parent")
    s = sign_test(parent, child, what="the child and its parent")
    significant = s["p"] < 1 - level
    if d["high"] < 0 and significant:
        call = "worse"
    elif d["low"] > 0 and significant:
        call = "better"
    elif d["high"] < min_gain and (last or not first or acted is None or acted == 0 or acted >= MIN_ACTED):
        call = "futile"
    else:
        call = "inconclusive" if last else "continue"
    return {"n": d["n"], "draws": d["draws"], "diff": d["diff"], "low": d["low"], "high": d["high"],
            "wins": s["wins"], "losses": s["losses"], "p": s["p"], "acted": acted, "call": call}


def against_ancestor(call: dict, ancestor: int, vs_ancestor: dict, last: bool) -> dict:
    """A stage's call for a child of an unaccepted parent: ``better`` only when it is better than
    its nearest accepted ancestor too (else raced on to the last stage, there ``inconclusive``)."""
    out = {**call, "ancestor": {"index": ancestor, **vs_ancestor}}
    if call["call"] == "better" and vs_ancestor["call"] != "better":
        out["call"] = "inconclusive" if last else "continue"
    return out


def merge_stage(stage_dir: Path, into: Path) -> dict:
    """A stage's results and evidence folded into the candidate's adaptation folder: results.json
    over every rollout it has so far (summaries recomputed), evidence files side by side."""
    from adahvla_jax.engine import Outcome
    from adahvla_jax.evaluate import write_json
    from adahvla_jax.summary import summarize
    from adahvla_jax.worlds import get_world
    new = json.loads((stage_dir / "results.json").read_text())
    old_f = into / "results.json"
    per = (json.loads(old_f.read_text())["per_instance"] if old_f.exists() else []) + new["per_instance"]
    (into / "evidence").mkdir(parents=True, exist_ok=True)
    for f in (stage_dir / "evidence").glob("*.msgpack"):
        f.replace(into / "evidence" / f.name)
    from adahvla_jax.replay import ROWS, SUFFIX
    if (stage_dir / ROWS).is_dir():  # the recorded rows a later child replays (adahvla_jax.replay)
        (into / ROWS).mkdir(parents=True, exist_ok=True)
        for f in (stage_dir / ROWS).glob(f"*{SUFFIX}"):
            f.replace(into / ROWS / f.name)
    merged = {**new, **summarize([Outcome(**o) for o in per], new["repeats"], get_world(new["world"]).metric_keys())}
    write_json(old_f, merged)
    shutil.rmtree(stage_dir, ignore_errors=True)
    return merged


def scored_rows(folder: Path) -> dict:
    f = folder / "results.json"
    return rows(json.loads(f.read_text())["per_instance"]) if f.exists() else {}


def acted(folder: Path, instances: set) -> int:
    """In how many of a child's rollouts on these instances its decisions (or asks) differed from
    its shadow parent's (``divergence``, adahvla_jax.attribution)."""
    f = folder / "results.json"
    per = json.loads(f.read_text())["per_instance"] if f.exists() else []
    return sum(1 for o in per if o["instance_id"] in instances and o.get("divergence"))
