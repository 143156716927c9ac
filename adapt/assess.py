"""Behavioural assessment of a child against its parent on the same instances and seeds.

Rollouts are deterministic per (instance, repeat), so the attribution inputs are measured, not
guessed: u (mechanism triggered) is whether the child's changed code logged its tag, and at which
R_i first; v (pre-trigger divergence) is whether parent and child decided differently before that
R_i. The attribution gate chi = 1{u = 1 and v = 0}; only gated instances count as targeted evidence.
"""

from __future__ import annotations

from pathlib import Path

from adahvla_jax.evidence import read

_DECISION = ("query", "refresh", "stop", "goal_index", "progress", "mode", "vla_frames")


def _by_rollout(evidence_dir: Path) -> dict:
    out = {}
    for f in sorted(Path(evidence_dir).glob("*.msgpack")):
        doc = read(f)
        out[(doc["instance"], doc["repeat"])] = doc
    return out


def _decisions(doc) -> list:
    return [tuple(r["handoff"][k] for k in _DECISION) for r in doc["records"] if "handoff" in r]


def compare(parent_dir: Path, child_dir: Path, tag: str) -> dict:
    parent, child = _by_rollout(parent_dir), _by_rollout(child_dir)
    rows = []
    for key in sorted(set(parent) & set(child)):
        p, c = parent[key], child[key]
        trigger = next((r["R"] for r in c["records"] if tag in r.get("handoff", {}).get("mechanisms", [])), None)
        u = 0 if trigger is None else 1
        if u:
            dp, dc = _decisions(p), _decisions(c)
            n = min(trigger, len(dp), len(dc))
            v = int(dp[:n] != dc[:n] or (trigger > len(dp)))
        else:
            v = None  # undetermined: nothing triggered, so nothing to attribute
        ps, cs = bool(p["outcome"]["metrics"].get("success")), bool(c["outcome"]["metrics"].get("success"))
        rows.append({"instance": key[0], "repeat": key[1], "u": u, "v": v, "chi": int(u == 1 and v == 0),
                     "trigger_R": trigger, "parent_success": ps, "child_success": cs,
                     "parent_goals": p["outcome"]["goals_reached"], "child_goals": c["outcome"]["goals_reached"]})
    gated = [r for r in rows if r["chi"]]
    targeted = sum(int(r["child_success"]) - int(r["parent_success"]) for r in gated)
    targeted_goals = sum(r["child_goals"] - r["parent_goals"] for r in gated)
    overall = sum(int(r["child_success"]) - int(r["parent_success"]) for r in rows)
    regressions = [r for r in rows if r["parent_success"] and not r["child_success"]]
    newly_failing_signature = any(not r["child_success"] and r["child_goals"] > r["parent_goals"] for r in rows)
    return {"rows": rows, "n": len(rows), "n_triggered": sum(r["u"] for r in rows), "n_gated": len(gated),
            "targeted_effect": targeted, "targeted_goal_effect": targeted_goals, "overall_effect": overall,
            "child_successes": sum(r["child_success"] for r in rows),
            "parent_successes": sum(r["parent_success"] for r in rows),
            "regressions": [(r["instance"], r["repeat"]) for r in regressions],
            "newly_exposed_failure": newly_failing_signature}


def verdict(cmp: dict) -> str:
    """The hypothesis-support change a comparison justifies: 'supported', 'falsified', 'untested'."""
    if cmp["n_gated"] == 0:
        return "untested"
    if cmp["targeted_effect"] > 0 or (cmp["targeted_effect"] == 0 and cmp["targeted_goal_effect"] > 0):
        return "supported"
    return "falsified"
