"""Behavioural assessment of a child against its parent on the same instances and draws.

Rollouts are deterministic per draw (instance, seed, repeat), so the attribution inputs are
measured by the evaluator, not told by the revision: the child was scored with its parent as a
shadow (adahvla_jax.attribution), so u (mechanism triggered) is whether their asks or decisions
ever differed on the child's observations, at which R_i first, and in which mechanism family;
v (pre-trigger divergence) is whether the parent's own rollout decided differently before that
R_i (it cannot, the parent being deterministic, unless a rollout was not replayed exactly). The
attribution gate chi = 1{u = 1, v = 0 and the family that moved is one the hypothesis names} (a
new query with no other change is what the task plan and recovery both write: either may claim it);
only gated instances count as targeted evidence. The revision's own tags (Handoff.mechanisms)
are kept in each row as explanation and decide nothing.
"""

from __future__ import annotations

from pathlib import Path

from adahvla_jax.attribution import WORLD_FIELDS, families, hypothesis_families
from adahvla_jax.evidence import derived


def _by_rollout(evidence_dir: Path) -> dict:
    out = {}
    for f in sorted(Path(evidence_dir).glob("*.msgpack")):
        draw, rollout = derived(f, _assessed)
        out[draw] = rollout
    return out


def _assessed(doc: dict) -> tuple:
    """What a comparison reads of a rollout: its draw, outcome and decisions."""
    decisions = [tuple(r["handoff"][k] for k in WORLD_FIELDS) for r in doc["records"] if "handoff" in r]
    return (doc["instance"], doc.get("seed"), doc["repeat"]), {"outcome": doc["outcome"], "decisions": decisions}


def compare(parent_dir: Path, child_dir: Path, hypothesis: dict | None) -> dict:
    """The child's rollouts against its parent's on the same draws (a parent's files are decoded
    once for all its children: adahvla_jax.evidence.derived)."""
    parent, child = _by_rollout(parent_dir), _by_rollout(child_dir)
    claimed = hypothesis_families(hypothesis)
    rows = []
    for key in sorted(set(parent) & set(child)):
        p, c = parent[key], child[key]
        div = c["outcome"].get("divergence") or {}
        u = int(bool(div))
        trigger = div.get("R") if u else None
        moved = div.get("family")  # None where the shadow itself failed: nothing attributable
        if u:
            dp, dc = p["decisions"], c["decisions"]
            n = min(trigger, len(dp), len(dc))
            v = int(dp[:n] != dc[:n] or (trigger > len(dp)))
        else:
            v = None  # undetermined: nothing triggered, so nothing to attribute
        ps, cs = bool(p["outcome"]["metrics"].get("success")), bool(c["outcome"]["metrics"].get("success"))
        rows.append({"instance": key[0], "seed": key[1], "repeat": key[2], "u": u, "v": v,
                     "family": moved, "attributed": int(u == 1 and bool(families(moved) & claimed)),
                     "chi": int(u == 1 and v == 0 and bool(families(moved) & claimed)), "trigger_R": trigger,
                     "parent_success": ps, "child_success": cs, "tags": div.get("child_tags", []),
                     "parent_goals": p["outcome"]["goals_reached"], "child_goals": c["outcome"]["goals_reached"]})
    gated = [r for r in rows if r["chi"]]
    targeted = sum(int(r["child_success"]) - int(r["parent_success"]) for r in gated)
    targeted_goals = sum(r["child_goals"] - r["parent_goals"] for r in gated)
    overall = sum(int(r["child_success"]) - int(r["parent_success"]) for r in rows)
    regressions = [r for r in rows if r["parent_success"] and not r["child_success"]]
    newly_failing_signature = any(not r["child_success"] and r["child_goals"] > r["parent_goals"] for r in rows)
    moved_count = {}
    for r in rows:
        if r["u"]:
            moved_count[r["family"] or "shadow failed"] = moved_count.get(r["family"] or "shadow failed", 0) + 1
    return {"rows": rows, "n": len(rows), "n_triggered": sum(r["u"] for r in rows), "n_gated": len(gated),
            "claimed_families": sorted(claimed), "moved_families": moved_count,
            "targeted_effect": targeted, "targeted_goal_effect": targeted_goals, "overall_effect": overall,
            "child_successes": sum(r["child_success"] for r in rows),
            "parent_successes": sum(r["parent_success"] for r in rows),
            "regressions": [(r["instance"], r["seed"], r["repeat"]) for r in regressions],
            "newly_exposed_failure": newly_failing_signature}


def verdict(cmp: dict) -> str:
    """The hypothesis-support change a comparison justifies: 'supported', 'falsified', 'untested'."""
    if cmp["n_gated"] == 0:
        return "untested"
    if cmp["targeted_effect"] > 0 or (cmp["targeted_effect"] == 0 and cmp["targeted_goal_effect"] > 0):
        return "supported"
    return "falsified"
