"""The run report (report.html + PNGs): the held-out table, each candidate's hypothesis, diff,
race and verdict with its decisive boundary's frames (adapt.report_candidates), test SR per
candidate index over restarts (the paper's Fig. 3, when candidates were tested), each restart's
revision graph, top-down paths of Single VLA / Initial / Adapted on the same instances, and the
runs of the same suite and budget beside this one, labelled by the flags they differ in."""

from __future__ import annotations

import html
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _restarts(out: Path):
    return sorted(p for p in out.glob("restart_*") if (p / "graph.json").exists())


def fig3(out: Path) -> Path | None:
    per = {}
    for r in _restarts(out):
        for d in sorted((r / "test").glob("all_c*")):
            res = json.loads((d / "results.json").read_text())
            per.setdefault(int(d.name[5:]), []).append(res["success_rate"])
    if not per:  # --report-test-repeats 0: no candidate curve was tested, so no plot
        return None
    fig, ax = plt.subplots(figsize=(6, 3.2))
    if per:
        idx = sorted(per)
        m = np.array([np.mean(per[i]) for i in idx]) * 100
        s = np.array([np.std(per[i], ddof=1) if len(per[i]) > 1 else 0 for i in idx]) * 100
        ax.errorbar(idx, m, yerr=s, marker="o", capsize=3)
        ax.set_xticks(idx)
    ax.set_xlabel("candidate index")
    ax.set_ylabel("test SR (%)")
    ax.set_title("held-out success per candidate (mean ± SD over restarts)", fontsize=9)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = out / "fig3_test_sr.png"
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def draw_graph(rdir: Path) -> Path:
    g = json.loads((rdir / "graph.json").read_text())
    nodes = g["nodes"]
    fig, ax = plt.subplots(figsize=(7, 0.6 + 0.45 * len(nodes)))
    for n in nodes:
        y = -n["index"]
        x = n.get("depth", 0)
        color = {"evaluated": "tab:blue", "ineligible": "tab:gray"}.get(n["status"], "tab:orange")
        if n["index"] == g.get("selected"):
            color = "tab:green"
        ax.plot(x, y, "o", color=color, ms=9)
        sr = f"{n['adapt']['success_rate'] * 100:.0f}%" if n.get("adapt") else n["status"]
        a = n.get("assessment") or {}
        label = f"c{n['index']:02d} {n.get('revision') or 'initial'}  adapt SR {sr}"
        if a:
            label += f"  [{a['verdict']}, gated {a['n_gated']}/{a['n']}]"
        ax.text(x + 0.15, y, label, va="center", fontsize=7)
        if n.get("parent") is not None:
            p = nodes[n["parent"]]
            ax.plot([p.get("depth", 0), x], [-p["index"], y], color="0.6", lw=1)
    ax.set_xlim(-0.5, max(n.get("depth", 0) for n in nodes) + 4)
    ax.axis("off")
    ax.set_title(f"{rdir.name}: revision graph (green: selected)", fontsize=9)
    fig.tight_layout()
    path = rdir / "graph.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


_NOT_FLAGS = ("out", "resume", "jax_cache", "local_processes", "max_batch", "api_key_env", "world")


def _flags(mine: dict, theirs: dict) -> str:
    """The arguments a sibling run was started with that differ from this run's, as flags."""
    out = []
    for k in sorted(set(mine) | set(theirs)):
        if k in _NOT_FLAGS or mine.get(k) == theirs.get(k) or k not in theirs:
            continue
        v = theirs[k]
        flag = "--" + k.replace("_", "-")
        out.append(flag if v is True else f"no {flag}" if v is False else
                   f"{flag} {','.join(map(str, v)) if isinstance(v, list) else v}")
    return " ".join(out)


def _ablation_rows(out: Path):
    """This run and the sibling folders that are runs of the same suite and budget (adapt run
    folders with a selected.json), each labelled by the flags it differs from this run in."""
    mine_cfg = out / "config.json"
    if not mine_cfg.exists():
        return []
    mine = json.loads(mine_cfg.read_text())["args"]
    rows = []
    for d in sorted(p for p in out.parent.iterdir() if p.is_dir()):
        sel, cfg = d / "selected.json", d / "config.json"
        if not (sel.exists() and cfg.exists()):
            continue
        try:
            theirs = json.loads(cfg.read_text())["args"]
            s = json.loads(sel.read_text())
        except (ValueError, KeyError):
            continue
        if (theirs.get("suite") != mine.get("suite") or theirs.get("budget") != mine.get("budget")
                or s.get("design")):  # a design run has no test figure to compare
            continue
        graphs = [json.loads(g.read_text()) for g in sorted(d.glob("restart_*/graph.json"))]
        evaluated = sum(sum(n["status"] == "evaluated" for n in g["nodes"]) for g in graphs)
        verdicts = {"supported": 0, "falsified": 0, "untested": 0}
        for g in graphs:
            for n in g["nodes"]:
                if n.get("assessment") and n["assessment"].get("verdict") in verdicts:
                    verdicts[n["assessment"]["verdict"]] += 1
        chosen = ", ".join(f"c{r['candidate']:02d}" for r in s["restarts"])
        label = "this run" if d.resolve() == out.resolve() else (_flags(mine, theirs) or "the same flags")
        rows.append((d.name, label, s["success_rate"], s["success_rate_sd"], len(s["restarts"]), evaluated, chosen,
                     "/".join(str(verdicts[k]) for k in ("supported", "falsified", "untested"))))
    return rows if len(rows) > 1 else []  # this run alone is no comparison


def calls_rows(out: Path) -> list[tuple]:
    """Per restart: the agents' calls (restart_k/calls.jsonl) and the reasoner's (every evaluation
    folder's calls.jsonl; a batch's calls are in each of its candidates' folders, counted once)."""
    from harness.llm import summarize_calls
    rows = []
    for r in _restarts(out):
        for who, paths in (("agents", [r / "calls.jsonl"]),
                           ("reasoner", sorted(p for p in r.rglob("calls.jsonl") if p.parent != r))):
            s = summarize_calls(paths)
            if s["attempts"]:
                rows.append((r.name, who, s))
    return rows


def _calls_table(out: Path) -> list[str]:
    rows = calls_rows(out)
    if not rows:
        return []
    parts = ["<h2>LLM and reasoner calls</h2><table border=1 cellpadding=4><tr><th>restart</th><th>role</th>"
             "<th>calls</th><th>attempts</th><th>failed calls</th><th>failed attempts by kind</th>"
             "<th>tokens (estimated)</th><th>s waiting</th><th>s in calls</th></tr>"]
    for name, who, s in rows:
        kinds = ", ".join(f"{k} {v}" for k, v in s["failures"].items()) or "none"
        parts.append(f"<tr><td>{html.escape(name)}</td><td>{who}</td><td>{s['calls']}</td><td>{s['attempts']}</td>"
                     f"<td>{s['failed_calls']}</td><td>{html.escape(kinds)}</td>"
                     f"<td>{s['total_tokens']} ({s['estimated_tokens']})</td><td>{s['seconds_waiting']}</td>"
                     f"<td>{s['seconds_in_calls']}</td></tr>")
    parts.append("</table>")
    return parts


def _reference_table(ref: dict | None) -> list[str]:
    """The test split's reference rows (selected.json "reference"), every SR with its interval."""
    if not ref or not ref.get("success_rate"):
        return []
    pct = lambda v: f"{v * 100:+.1f}"  # noqa: E731
    parts = ["<h2>Held-out test: against the baselines and the ceiling</h2><p>95 % intervals by a two-stage "
             "bootstrap over the test instances and their draws (seed, repeat); differences pair identical "
             "draws (adahvla_jax.stats).</p>"
             "<table border=1 cellpadding=4><tr><th>harness</th><th>test SR (%) [95 % CI]</th><th>instances</th>"
             "<th>draws each</th></tr>"]
    parts += [f"<tr><td>{html.escape(k)}</td><td>{r['success_rate'] * 100:.1f} [{r['low'] * 100:.1f}, "
              f"{r['high'] * 100:.1f}]</td><td>{r['n']}</td><td>{r.get('draws', '')}</td></tr>"
              for k, r in ref["success_rate"].items()]
    parts.append("</table><table border=1 cellpadding=4><tr><th>paired difference</th><th>points [95 % CI]</th>"
                 "<th>interval excludes 0</th></tr>")
    parts += [f"<tr><td>{html.escape(k)}</td><td colspan=2>refused: {html.escape(d['refused'])}</td></tr>"
              if "refused" in d else
              f"<tr><td>{html.escape(k)}</td><td>{pct(d['diff'])} [{pct(d['low'])}, {pct(d['high'])}]</td>"
              f"<td>{'yes' if d['excludes_zero'] else 'no'}</td></tr>" for k, d in ref["differences"].items()]
    parts.append("</table>")
    return parts


def _timing_table(out: Path) -> list[str]:
    """Where the run's wall time went, by phase (timings.json)."""
    f = out / "timings.json"
    if not f.exists():
        return []
    t = json.loads(f.read_text())
    rows = [*t["phases_s"].items(), ("other (imports, bookkeeping)", t["other_s"])]
    return (["<h2>Time by phase</h2><table border=1 cellpadding=4><tr><th>phase</th><th>s</th><th>%</th></tr>"]
            + [f"<tr><td>{html.escape(k)}</td><td>{v:.1f}</td><td>{100 * v / max(t['wall_s'], 1e-9):.0f}</td></tr>"
               for k, v in rows]
            + [f"<tr><td><b>wall</b></td><td><b>{t['wall_s']:.1f}</b></td><td>100</td></tr></table>"])


def _frames_strip(out: Path, sel: dict) -> list[str]:
    """The boundary frames of one held-out rollout of the first restart's selected harness, as its
    evidence holds them (ray-cast or rendered: --evidence-frames)."""
    import base64

    from adahvla_jax.evidence import read, sample
    r = (sel.get("restarts") or [{}])[0]
    files = sorted((out / f"restart_{r.get('restart', 0)}" / "test" / f"c{r.get('candidate', 0):02d}"
                    / "evidence").glob("*.msgpack"))
    if not files:
        return []
    doc = read(files[0])
    imgs = [f"<figure style='display:inline-block;margin:4px'><img width=320 src='data:image/jpeg;base64,"
            f"{base64.b64encode(rec['frame_jpeg']).decode()}'><figcaption>R_{rec['R']}: "
            f"{html.escape(str(rec.get('handoff', {}).get('query', ''))[:60])}</figcaption></figure>"
            for rec in sample(doc)]
    return [f"<h2>Frames of {html.escape(doc['key'])}</h2>", *imgs]


def write_report(out: Path) -> Path:
    out = Path(out)
    f3 = fig3(out)
    graphs = [draw_graph(r) for r in _restarts(out)]
    sel = json.loads((out / "selected.json").read_text())
    traj = out / "trajectories.png"
    design = bool(sel.get("design"))
    headline = ("<p>Design run (--design): the adaptation split only; nothing held out was rolled out.</p>" if design
                else f"<p>Adapted harness, held-out test SR: <b>{sel['success_rate'] * 100:.1f} %</b>"
                + (f" ± {sel['success_rate_sd'] * 100:.1f} (SD over {len(sel['restarts'])} restarts)"
                   if len(sel["restarts"]) > 1 else " (one restart; its interval is in the table below)") + ".</p>")
    parts = [f"<h1>AdaHVLA adaptation: {html.escape(str(sel.get('suite')))}</h1>", headline,
             "<table border=1 cellpadding=4><tr><th>restart</th><th>selected</th><th>revisions</th>"
             f"<th>adapt SR</th>{'' if design else '<th>test SR</th>'}</tr>"]
    for r in sel["restarts"]:
        parts.append(f"<tr><td>{r['restart']}</td><td>c{r['candidate']:02d}</td>"
                     f"<td>{html.escape(' + '.join(r['revision_chain']) or 'initial')}</td>"
                     f"<td>{r['adapt_success_rate'] * 100:.1f}</td>"
                     + ("" if design else f"<td>{r['success_rate'] * 100:.1f}</td>") + "</tr>")
    parts.append("</table>")
    parts += _reference_table(sel.get("reference"))
    rows = _ablation_rows(out)
    if rows:
        parts.append("<h2 id='siblings'>Runs side by side (same suite and budget)</h2><table border=1 cellpadding=4>"
                     "<tr><th>run</th><th>flags (against this run)</th><th>test SR (%) ± SD over restarts</th>"
                     "<th>restarts</th><th>candidates evaluated"
                     "</th><th>selected</th><th>verdicts supported/falsified/untested</th></tr>")
        parts += [f"<tr><td>{html.escape(n)}</td><td>{html.escape(f)}</td><td>{m * 100:.1f} ± {s * 100:.1f}</td>"
                  f"<td>{k}</td><td>{e}</td><td>{c}</td><td>{v}</td></tr>" for n, f, m, s, k, e, c, v in rows]
        parts.append("</table>")
    from adapt.report_candidates import CSS, candidate_sections
    for r in _restarts(out):
        parts += candidate_sections(r)
    parts += _calls_table(out)
    parts += _timing_table(out)
    parts += _frames_strip(out, sel)
    if f3 is not None:
        parts.append(f"<h2>Test SR per candidate index</h2><img src='{f3.name}'>")
    if traj.exists():
        parts.append(f"<h2>Single VLA, Initial and Adapted on the same instances</h2><img src='{traj.name}' width=900>")
    for gpath in graphs:
        parts.append(f"<h2>{gpath.parent.name}</h2><img src='{gpath.relative_to(out)}'>")
    path = out / "report.html"
    path.write_text("<!doctype html><html><head><meta charset='utf-8'><title>AdaHVLA adaptation report</title>"
                    f"<style>{CSS}</style></head><body style='font-family:sans-serif;max-width:1100px'>"
                    + "\n".join(parts) + "</body></html>", encoding="utf-8")
    return path
