"""Offline analysis agent: rollout evidence -> observed events, a failure signature, and testable
coordination hypotheses (mechanism, supporting evidence by request id, expected effect, observable
indicator, falsifier). Rule-based and deterministic; it reads only adaptation-split evidence.

Observed events are kept apart from explanations: ``events`` says what the logs show,
``hypotheses`` say why, each pointing back at the events' request ids.
"""

from __future__ import annotations

import re
from collections import Counter
from pathlib import Path

from adahvla_jax.evidence import read


def rollout_events(doc: dict) -> tuple[list[dict], str]:
    """Events of one rollout and its failure signature ('' when it succeeded)."""
    recs = [r for r in doc["records"] if "handoff" in r]
    events, last_advance, recovers_after = [], None, 0
    for r in recs:
        h = r["handoff"]
        if h["progress"] in ("advance", "rollback", "complete"):
            events.append({"R": r["R"], "event": f"progress {h['progress']} to goal {h['goal_index']}"})
            if h["progress"] == "advance":
                last_advance, recovers_after = r["R"], 0
        if "recover" in h["mechanisms"]:
            events.append({"R": r["R"], "event": f"recovery started: {h['query']!r}"})
            recovers_after += 1
        if h["stop"]:
            events.append({"R": r["R"], "event": "harness declared the task complete"})
    out = doc["outcome"]
    success = bool(out["metrics"].get("success"))
    m = out["metrics"]
    where = (f"{m['stages_done']} stages done" if "stages_done" in m
             else f"final distance {m.get('navigation_error', float('nan')):.2f} m")
    events.append({"R": recs[-1]["R"] if recs else 0,
                   "event": f"episode ended: {out['status']}, success={success}, {where}"})
    if success:
        return events, ""
    if out["status"] == "failed":
        return events, "harness_error"
    if out["metrics"].get("declared_complete"):
        reached, holds = m.get("stage_reached"), m.get("stage_holds")
        if reached and not all(reached[:-1]):  # the plan moved past a stage that never held
            return events, "stage_skipped"
        if reached and all(reached) and holds and holds[-1]:  # all done once, an earlier one undone since
            return events, "stage_undone"
        return events, "premature_completion"
    if last_advance is not None and recovers_after >= 3:
        return events, "lost_after_advance"
    if sum("recovery started" in e["event"] for e in events) >= 6:
        return events, "recover_thrash"
    return events, "generic"


# failure signature -> mechanism families it implicates, the first the primary explanation. A
# signature names what the logs show; a family is where a fix could sit; never a particular edit.
FAMILIES_OF = {
    "stall": (("recovery", "view and position stopped changing: the harness never changed viewpoint"),
              ("completion", "the VLA stopped where its skill ends and the harness never accepted it"),
              ("task_plan", "the plan kept a goal the robot could not make progress on")),
    "repeated_question": (("context", "the same question on the same frames got the same answer: other frames "
                                      "or another view were never tried"),
                          ("progress", "progress was judged again and again from evidence that did not change")),
    "disagreement": (("completion", "the VLA had stopped while the reasoner held the goal unconfirmed"),
                     ("progress", "the reasoner and the VLA disagreed on whether the goal was reached"),
                     ("context", "the reasoner judged from frames that do not show what the VLA stopped by")),
    "premature_stop": (("completion", "the task was declared complete while it was not"),
                       ("progress", "a goal counted as reached too early"),
                       ("context", "the completion check saw frames that made it look done")),
    "unseen_stop": (("completion", "the VLA reported its skill done where the reasoner could not see the goal's "
                                   "target, and the harness neither accepted the stop nor found a view of it"),
                    ("progress", "the goal was held unconfirmed for want of a view, not for evidence against it"),
                    ("context", "the reasoner was shown only frames where the target is hidden")),
    "lost_target": (("recovery", "the target stayed out of view through the corrections"),
                    ("task_plan", "the goal was kept although its target could not be found"),
                    ("context", "where the target went out of view was not shown to the reasoner")),
    "stage_undone": (("completion", "an earlier stage was undone and the completion check did not notice"),
                     ("recovery", "nothing went back to the undone stage")),
    "rolled_back": (("completion", "the completion check sent the plan back to goals it had confirmed, and the "
                                   "episode ran out of time doing them again"),
                    ("progress", "goals were confirmed and later found undone: the confirmations did not hold")),
    "no_progress": (("progress", "the episode ran out of time without a specific pattern"),
                    ("recovery", "nothing corrected the run")),
}
_RUN = 6  # consecutive boundaries that make a pattern (4 where the VLA stopped)


def _longest(flags) -> tuple[int, int]:
    """(length, end index) of the longest run of true flags."""
    best, end, n = 0, -1, 0
    for k, f in enumerate(flags):
        n = n + 1 if f else 0
        if n > best:
            best, end = n, k
    return best, end


def _done_unseen(rec: dict) -> bool:
    """At this boundary the executor reported its skill done (stopped, and not failed: only where
    it reports failures) and every goal_status reply said the target is not in view."""
    fb = rec.get("feedback") or {}
    seen = [r.get("visible") for (kind, *_), r in zip(rec.get("asks", []), rec.get("replies", []))
            if kind == "goal_status" and r]
    return bool(fb.get("stopped")) and fb.get("failed") is False and bool(seen) and not any(seen)


def failure_signatures(doc: dict) -> list[tuple[str, list]]:
    """The failure patterns one failed rollout's evidence shows (several may), each with the request
    ids where it shows; [] for a success. Read from the records: the harness's handoffs, the VLA's
    actions, the executor feedback and reasoner replies the harness received, and the recorded
    path, never from the instance's goals."""
    out = doc["outcome"]
    if out["metrics"].get("success") or out["status"] == "failed":
        return []
    recs = [r for r in doc["records"] if "handoff" in r]
    R = [r["R"] for r in recs]
    found = []

    def add(sig, flags, need=_RUN):
        n, end = _longest(flags)
        if n >= need:
            found.append((sig, R[end - n + 1:end + 1][-5:]))
    pose = [list(r.get("pose") or []) for r in recs]
    still = [k > 0 and len(pose[k]) == len(pose[k - 1]) and
             max((abs(a - b) for a, b in zip(pose[k], pose[k - 1])), default=1.0) < 0.02 for k in range(len(recs))]
    hold = [r["handoff"].get("progress") == "hold" and not r["handoff"].get("stop") for r in recs]
    add("stall", [s and h for s, h in zip(still, hold)])
    answer = [(r["handoff"].get("goal_index"), re.sub(r"^R_\d+:\s*", "", r["handoff"].get("evidence", ""))) for r in recs]
    add("repeated_question", [k > 0 and answer[k] == answer[k - 1] and hold[k] for k in range(len(recs))])
    vla_stop = [bool(r.get("vla_actions")) and r["vla_actions"][-1] == "stop" for r in recs]
    add("disagreement", [v and h for v, h in zip(vla_stop, hold)], need=4)
    # a done report overridden without a view: once is a pattern (the retry moves the arm, so
    # it seldom repeats at consecutive boundaries)
    unseen = [r["R"] for r, h in zip(recs, hold) if h and _done_unseen(r)]
    if unseen:
        found.append(("unseen_stop", unseen[-5:]))
    add("lost_target", [r["handoff"].get("mode") == "recover" and h for r, h in zip(recs, hold)])
    back = [r["R"] for r in recs if r["handoff"].get("progress") == "rollback"]
    m = out["metrics"]
    if len(back) >= 2 and not m.get("declared_complete"):  # sent back again and again, and out of time
        found.append(("rolled_back", back[-5:]))
    if m.get("declared_complete"):
        holds = m.get("stage_holds")
        sig = "stage_undone" if holds and m.get("stage_reached") and all(m["stage_reached"]) else "premature_stop"
        found.append((sig, [r["R"] for r in recs if r["handoff"].get("stop")][-1:]))
    return found or [("no_progress", R[-3:])]


def family_hypotheses(observed: dict, merged: bool = False) -> list[dict]:
    """Mechanism-family hypotheses from the failure patterns, heaviest first: weight = the failed
    rollouts the pattern explains (a rollout showing several patterns shares its one among them),
    times 1 for the primary family, 0.5 for the others. ``merged`` (the
    --merge-evidence-hypotheses ablation): no evidence, equal weights, in the order first seen."""
    counts, refs, out = observed.get("failure_counts", {}), observed.get("failure_refs", {}), []
    weights = observed.get("failure_weights", counts)
    for sig, n in counts.items():
        for k, (family, why) in enumerate(FAMILIES_OF.get(sig, ())):
            out.append({"signature": sig, "mechanism": family, "direction": "unit", "hypothesis": why,
                        "evidence": [] if merged else refs.get(sig, [])[:5], "rollouts": n,
                        "weight": 1.0 if merged else weights[sig] * (1.0 if k == 0 else 0.5),
                        "secondary": k > 0})
    if not merged:
        out.sort(key=lambda h: -h["weight"])
    return out


def observe(evidence_dir: Path | str) -> dict:
    """What one candidate's adaptation rollouts show: events and a failure signature per rollout,
    signature counts, and the request ids that point at each signature."""
    per_rollout, counts, refs, fcounts, frefs, fweights = [], Counter(), {}, Counter(), {}, Counter()
    for f in sorted(Path(evidence_dir).glob("*.msgpack")):
        doc = read(f)
        events, sig = rollout_events(doc)
        failures = failure_signatures(doc)
        per_rollout.append({"rollout": doc["key"], "signature": sig, "events": events,
                            "failures": [s for s, _ in failures]})
        for s, ids in failures:
            fcounts[s] += 1
            fweights[s] += 1.0 / len(failures)
            frefs.setdefault(s, []).append({"rollout": doc["key"], "request_ids": ids})
        if sig:
            counts[sig] += 1
            key_events = [e["R"] for e in events if "progress" in e["event"] or "complete" in e["event"]]
            refs.setdefault(sig, []).append({"rollout": doc["key"], "request_ids": key_events[-3:]})
    dominant = counts.most_common(1)[0][0] if counts else ""
    return {"signature": dominant, "signature_counts": dict(counts), "refs": refs, "rollouts": per_rollout,
            "failure_counts": dict(fcounts), "failure_refs": frefs, "failure_weights": dict(fweights)}


def analyse(evidence_dir: Path | str, tried: set[str] = frozenset(), memory=None) -> dict:
    """Analysis of one candidate's adaptation rollouts, with hypotheses from the catalogue."""
    from adapt.catalogue import CATALOGUE
    seen_ = observe(evidence_dir)
    dominant, counts, refs, per_rollout = (seen_["signature"], Counter(seen_["signature_counts"]), seen_["refs"],
                                           seen_["rollouts"])
    hypotheses = []
    for sig, n in counts.most_common():
        for rev in CATALOGUE:
            if sig not in (rev.signature, *rev.also) or rev.name in tried:
                continue
            prior = memory.support(rev.name, sig) if memory is not None else 0
            hypotheses.append({"revision": rev.name, "signature": sig, "mechanism": rev.mechanism,
                               "hypothesis": rev.hypothesis, "evidence": refs[sig][:5],
                               "expected_effect": rev.expected_effect, "indicator": rev.indicator,
                               "falsifier": rev.falsifier, "rollouts": n, "memory_support": prior,
                               "secondary": sig != rev.signature})
    for rev in CATALOGUE:  # generic ideas come last, when nothing specific is left
        if rev.signature == "generic" and rev.name not in tried and counts:
            hypotheses.append({"revision": rev.name, "signature": "generic", "mechanism": rev.mechanism,
                               "hypothesis": rev.hypothesis, "evidence": [], "rollouts": 0,
                               "expected_effect": rev.expected_effect, "indicator": rev.indicator,
                               "falsifier": rev.falsifier, "memory_support": 0, "secondary": False})
    # signatures by how many rollouts they explain; within one, revisions aimed at it before those
    # that also address it, then lessons from memory first
    hypotheses.sort(key=lambda h: (-h["rollouts"], h["secondary"], -h["memory_support"]))
    seen = set()  # a revision that addresses several signatures is proposed once, for the largest
    hypotheses = [h for h in hypotheses if not (h["revision"] in seen or seen.add(h["revision"]))]
    return {"signature": dominant, "signature_counts": dict(counts), "hypotheses": hypotheses,
            "rollouts": per_rollout}
