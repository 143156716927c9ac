"""report.html's candidates, one section each: what the agents proposed (the hypothesis), what they
changed (a unified diff of the candidate's source against its parent's, restart_k/candidates/), what
the race measured (each stage's paired adaptation interval against the parent) and the verdict, and
the decisive boundary as the reasoner saw it: for one rollout whose decisions diverged from the
parent's (the outcome's ``divergence``), the evidence frames at R_i around that boundary, the
parent's rollout beside the child's, each with its decision."""

from __future__ import annotations

import base64
import difflib
import html
import json
from pathlib import Path

from adahvla_jax.evidence import read, safe_name

CSS = """
.cand{border:1px solid #ccc;border-radius:6px;padding:8px 12px;margin:12px 0}
.cand h3{margin:4px 0}
pre.diff{background:#f7f7f7;font-size:12px;padding:6px;overflow-x:auto;max-height:420px}
pre.diff .add{color:#116329;background:#dafbe1}
pre.diff .del{color:#82071e;background:#ffebe9}
pre.diff .hunk{color:#0550ae}
.frames figure{display:inline-block;margin:3px;vertical-align:top;font-size:11px;max-width:250px}
.frames img{width:240px;image-rendering:pixelated;border:1px solid #999}
.frames .at img{border:3px solid #d1242f}
table.race td,table.race th{padding:2px 8px}
"""


def _pp(v: float) -> str:
    """An SR difference (0-1) in percentage points."""
    return f"{100 * v:+.1f}"


def source_diff(rdir: Path, node: dict, parent: dict) -> str:
    """The unified diff of a candidate's source against its parent's."""
    a = (rdir / parent["source"]).read_text().splitlines(keepends=True)
    b = (rdir / node["source"]).read_text().splitlines(keepends=True)
    return "".join(difflib.unified_diff(a, b, fromfile=parent["source"], tofile=node["source"], n=2))


def _diff_html(diff: str) -> str:
    rows = []
    for line in diff.splitlines():
        cls = ("hunk" if line.startswith("@@") else "add" if line.startswith("+") and not line.startswith("+++")
               else "del" if line.startswith("-") and not line.startswith("---") else "")
        rows.append(f"<span class='{cls}'>{html.escape(line)}</span>" if cls else html.escape(line))
    return "<pre class='diff'>" + ("\n".join(rows) or "(no change in the source)") + "</pre>"


def _hypothesis_html(node: dict) -> str:
    h = node.get("hypothesis") or {}
    if not h:
        return "<p>No hypothesis recorded.</p>"
    cited = "; ".join(f"{html.escape(str(e.get('rollout', '')).split('/')[2] if e.get('rollout', '').count('/') >= 2 else e.get('rollout', ''))}"
                      f" at R_{', R_'.join(str(r) for r in e.get('request_ids', []))}"
                      for e in h.get("evidence", [])[:4] if e.get("request_ids"))
    rows = [("hypothesis", h.get("hypothesis")), ("mechanism family", h.get("mechanism")),
            ("failure signature", h.get("signature")), ("edit", h.get("edit_hypothesis")),
            ("predicted effect", node.get("predicted_effect") or h.get("expected_effect")),
            ("would refute it", h.get("falsifier")), ("evidence cited", cited)]
    return "<table>" + "".join(f"<tr><th align=left>{k}</th><td>{html.escape(str(v))}</td></tr>"
                               for k, v in rows if v) + "</table>"


def _verdict_html(node: dict) -> str:
    a = node.get("assessment") or {}
    race = node.get("race") or a.get("race_stages") or []
    out = []
    if a:
        moved = ", ".join(f"{k} ({v})" for k, v in (a.get("moved_families") or {}).items()) or "none"
        out.append(f"<p><b>verdict: {html.escape(str(a.get('verdict')))}</b> (race: "
                   f"{html.escape(str(a.get('race', '')))}); claimed families "
                   f"{html.escape(', '.join(a.get('claimed_families') or []) or 'none')}, moved families "
                   f"{html.escape(moved)}; {a.get('n_gated', 0)} of {a.get('n', 0)} rollouts passed the "
                   f"attribution gate; successes {a.get('child_successes')} vs the parent's "
                   f"{a.get('parent_successes')}.</p>")
    if race:
        out.append("<table class='race' border=1><tr><th>stage: pool instances</th><th>draws each</th>"
                   "<th>rollouts it acted in</th><th>SR difference to the parent (points) [paired 95 % "
                   "interval]</th><th>to its accepted ancestor</th><th>call</th></tr>")
        out += [f"<tr><td>{s.get('n')}</td><td>{s.get('draws')}</td><td>{_or_dash(s.get('acted'))}</td>"
                f"<td>{_interval(s)}</td><td>{_ancestor(s.get('ancestor'))}</td>"
                f"<td>{html.escape(str(s.get('call')))}</td></tr>" for s in race]
        out.append("</table>")
    return "".join(out) or "<p>Not raced (not scored).</p>"


def _interval(s: dict) -> str:
    return f"{_pp(s['diff'])} [{_pp(s['low'])}, {_pp(s['high'])}]"


def _ancestor(a: dict | None) -> str:
    return "-" if not a else f"c{a['index']:02d}: {_interval(a)}, {html.escape(str(a.get('call')))}"


def _or_dash(v) -> str:
    return "-" if v is None else str(v)


def _results(d: Path) -> dict | None:
    f = d / "results.json"
    return json.loads(f.read_text()) if f.exists() else None


def _evidence_file(folder: Path, o: dict) -> Path | None:
    pattern = f"*_{safe_name(o['instance_id'])}_s{o.get('seed', 0)}_r{o['repeat']}.msgpack"
    return next(iter(sorted((folder / "evidence").glob(pattern))), None)


def decisive(rdir: Path, node: dict, parent: dict) -> dict | None:
    """One diverged rollout of the child and its parent's rollout of the same draw: a rollout whose
    success differs from the parent's first, else the first that diverged; None if none did."""
    child, par = _results(rdir / "adapt" / f"c{node['index']:02d}"), _results(rdir / "adapt" / f"c{parent['index']:02d}")
    if not child or not par:
        return None
    ok = {(o["instance_id"], o.get("seed", 0), o["repeat"]): bool(o["metrics"].get("success"))
          for o in par["per_instance"]}
    diverged = [o for o in child["per_instance"] if (o.get("divergence") or {}).get("R") is not None]
    if not diverged:
        return None
    key = lambda o: (o["instance_id"], o.get("seed", 0), o["repeat"])  # noqa: E731
    diverged.sort(key=lambda o: ok.get(key(o)) == bool(o["metrics"].get("success")))  # changed outcomes first
    o = diverged[0]
    cf = _evidence_file(rdir / "adapt" / f"c{node['index']:02d}", o)
    pf = _evidence_file(rdir / "adapt" / f"c{parent['index']:02d}", o)
    if cf is None or pf is None:
        return None
    return {"outcome": o, "parent_success": ok.get(key(o)), "child": read(cf), "parent": read(pf)}


def _frame(rec: dict | None, R: int, at: bool) -> str:
    if rec is None:
        return f"<figure><i>no decision at R_{R} (the rollout had ended)</i></figure>"
    h = rec.get("handoff") or {}
    img = (f"<img alt='R_{R}' src='data:image/jpeg;base64,{base64.b64encode(rec['frame_jpeg']).decode()}'>"
           if "frame_jpeg" in rec else "<i>(no frame: --evidence decisions)</i>")
    said = f"query “{h.get('query', '')}”; progress {h.get('progress')}, mode {h.get('mode')}"
    if h.get("mechanisms"):
        said += f"; logged {', '.join(h['mechanisms'])}"
    return (f"<figure class='{'at' if at else ''}'>{img}<figcaption><b>R_{R}</b> t={rec.get('t', 0):.1f} s: "
            f"{html.escape(said)}</figcaption></figure>")


def _frames_html(d: dict, parent_index: int, index: int) -> str:
    o, div = d["outcome"], d["outcome"]["divergence"]
    R = int(div["R"])
    rs = [r for r in (R - 1, R, R + 1) if r >= 0]
    rows = []
    for who, doc, name in (("parent", d["parent"], f"c{parent_index:02d}"), ("child", d["child"], f"c{index:02d}")):
        by = {r["R"]: r for r in doc["records"] if "handoff" in r}
        rows.append(f"<div class='frames'><b>{name} ({who})</b>: " + "".join(_frame(by.get(r), r, r == R) for r in rs)
                    + "</div>")
    diff = "; ".join(f"{k}: {html.escape(str(a))} → {html.escape(str(b))}"
                     for k, (a, b) in list((div.get("diff") or {}).items())[:4])
    won = {True: "succeeded", False: "failed", None: "?"}
    return (f"<p>Decisive boundary: <b>R_{R}</b> of {html.escape(o['instance_id'])} (seed {o.get('seed', 0)}, "
            f"repeat {o['repeat']}), family {html.escape(str(div.get('family')))}; the parent {won[d['parent_success']]}"
            f", the child {won[bool(o['metrics'].get('success'))]}. Parent → child at R_{R}: {diff}. The frames "
            f"are the evidence's, as the reasoner was shown them (red: R_{R}).</p>" + "".join(rows))


def candidate_sections(rdir: Path) -> list[str]:
    """One section per candidate with a parent, in index order."""
    g = json.loads((rdir / "graph.json").read_text())
    nodes = g["nodes"]
    parts = [f"<h2>{html.escape(rdir.name)}: candidates, why and what they did</h2>"]
    for n in nodes[1:]:
        if n.get("parent") is None:
            continue
        p = nodes[n["parent"]]
        sr = f"adapt SR {n['adapt']['success_rate']:.3f} (parent {p['adapt']['success_rate']:.3f})" \
            if n.get("adapt") and p.get("adapt") else html.escape(str(n.get("status")))
        sel = " — <b>selected</b>" if n["index"] == g.get("selected") else ""
        parts.append(f"<div class='cand' id='{rdir.name}-c{n['index']:02d}'><h3>c{n['index']:02d} ← c{p['index']:02d}"
                     f" + {html.escape(str(n.get('revision')))}{sel}</h3><p>{sr}</p>")
        parts.append("<h4>Hypothesis</h4>" + _hypothesis_html(n))
        parts.append("<h4>Diff against the parent</h4>" + _diff_html(source_diff(rdir, n, p)))
        parts.append("<h4>Verdict</h4>" + _verdict_html(n))
        d = decisive(rdir, n, p)
        parts.append("<h4>Decisive boundary</h4>" + (_frames_html(d, p["index"], n["index"]) if d else
                     "<p>No rollout's decisions diverged from the parent's (or its evidence was not kept).</p>"))
        parts.append("</div>")
    return parts
