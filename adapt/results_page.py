"""``python -m adapt.results_page``: docs/results.md, generated from run folders.

The page's tables are declared in ``docs/results/tables.json``: for each table its rows (a label
and a run folder, or one reference row of an adapt run), the paired differences to report, and
the command that made each run. Run folders are kept compact under ``docs/runs/`` (results.json
and selected.json files, no evidence): ``--run`` makes the missing ones with their commands (into
``runs/results/``, then compacts them there), and the page is rebuilt from what is there. A row
whose run folder is missing is left out with a note; no figure appears that no run folder backs.

    python -m adapt.results_page --run      # make the missing runs, then the page
    python -m adapt.results_page            # the page from the runs that exist
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

from adahvla_jax.stats import (DrawMismatch, bootstrap_sr, independent_difference, paired_difference, pooled,
                               rows)

ROOT = Path(__file__).resolve().parent.parent
SPEC = ROOT / "docs" / "results" / "tables.json"
STORE = ROOT / "docs" / "runs"
SCRATCH = ROOT / "runs" / "results"
CLIS = {"evaluate": "adahvla_jax.evaluate", "adapt": "adahvla_jax.adapt"}
# an adapt run's reference rows: where each one's test results are (adapt.cli._reference)
ADAPT_ROWS = {"Initial": ("restart_0/test/c00",), "Single VLA": ("baselines/test_single-vla",),
              "oracle ceiling": ("baselines/test_oracle",)}


def _results(folder: Path) -> dict | None:
    f = folder / "results.json"
    return json.loads(f.read_text()) if f.exists() else None


def load_row(run: Path, which: str | None) -> tuple[dict, dict] | None:
    """({instance: {draw: success}}, one results.json for provenance) of a row, or None."""
    if which is None:
        res = _results(run)
        return None if res is None else (rows(res["per_instance"]), res)
    if which == "Adapted":
        found = []
        for sel in sorted(run.glob("restart_*/selected.json")):
            res = _results(sel.parent / "test" / f"c{json.loads(sel.read_text())['candidate']:02d}")
            if res is None:
                return None
            found.append((rows(res["per_instance"]), res))
        return (pooled([f[0] for f in found]), found[0][1]) if found else None
    res = _results(run / ADAPT_ROWS[which][0])
    return None if res is None else (rows(res["per_instance"]), res)


def repo_relative(path: str) -> str:
    """A harness path as the checkout that ran it names it (relative to its root): the stored run
    folders name no folder of the machine they were made on."""
    p = Path(path)
    if not p.is_absolute():
        return path
    for parent in p.parents:
        if (parent / "pyproject.toml").exists():
            return str(p.relative_to(parent))
    return p.name


def compact(src: Path, dst: Path) -> None:
    """The files a page needs from a run folder (no evidence, no candidates' sources), naming no
    folder of the machine they were made on."""
    keep = ["results.json", "selected.json", "config.json", "timings.json", "restart_*/selected.json",
            "restart_*/test/c*/results.json", "baselines/test_*/results.json"]
    for pattern in keep:
        for f in src.glob(pattern):
            out = dst / f.relative_to(src)
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(json.dumps(_scrub(json.loads(f.read_text()), src.resolve()), indent=1))


def _scrub(doc, run: Path):
    """Every absolute path in a run file made machine-free: relative to the run folder (``run``,
    resolved) inside it, relative to the checkout inside one, else its last part (the models'
    unpacked copy, say)."""
    if isinstance(doc, dict):
        return {k: _scrub(v, run) for k, v in doc.items()}
    if isinstance(doc, list):
        return [_scrub(v, run) for v in doc]
    if isinstance(doc, str) and doc.startswith("/"):
        p = Path(doc)
        return str(p.relative_to(run)) if p.is_relative_to(run) else repo_relative(doc)
    return doc


def make_runs(spec: dict, only: set | None) -> None:
    for name, run in spec["runs"].items():
        if (only and name not in only) or (STORE / name).exists():
            continue
        out = SCRATCH / name
        shutil.rmtree(out, ignore_errors=True)
        cmd = [sys.executable, "-m", CLIS[run["cli"]], *run["args"], "--out", str(out)]
        if run["cli"] == "evaluate":
            cmd.append("--no-progress")
        print("$ " + " ".join(cmd[2:]), flush=True)
        subprocess.run(cmd, check=True, cwd=ROOT)
        compact(out, STORE / name)


def _pct(x: float, sign: bool = False) -> str:
    return f"{100 * x:+.1f}" if sign else f"{100 * x:.1f}"


def table_md(table: dict, spec: dict) -> list[str]:
    lines = [f"## {table['title']}", "", table.get("text", ""), ""]
    loaded, made, missing = {}, {}, []
    for row in table["rows"]:
        got = load_row(STORE / row["run"], row.get("row"))
        if got is None:
            missing.append(row["label"])
        else:
            loaded[row["label"]], made[row["run"]] = got[0], got[1]
    if not loaded:
        return lines + [f"_No run folder of this table exists yet (`python -m adapt.results_page --run`)._", ""]
    lines += ["| row | SR % [95 % CI] | instances x draws | seeds |", "| --- | --- | --- | --- |"]
    for label, r in loaded.items():
        s = bootstrap_sr(r)
        seeds = sorted({seed for d in r.values() for seed, _ in d})
        lines.append(f"| {label} | {_pct(s['diff'])} [{_pct(s['low'])}, {_pct(s['high'])}] | {s['n']} x {s['draws']} "
                     f"| {','.join(map(str, seeds))} |")
    pairs = [p for p in table.get("pairs", []) if p[0] in loaded and p[1] in loaded]
    if pairs:
        lines += ["", "| difference | points [95 % CI] | interval excludes 0 | pairing |", "| --- | --- | --- | --- |"]
    for a, b, *how in pairs:
        indep = how == ["independent"]
        try:
            d = independent_difference(loaded[a], loaded[b]) if indep else paired_difference(loaded[a], loaded[b])
            lines.append(f"| {b} − {a} | {_pct(d['diff'], True)} [{_pct(d['low'], True)}, {_pct(d['high'], True)}] "
                         f"| {'yes' if d['excludes_zero'] else 'no'} | "
                         f"{'instances; draws independent' if indep else 'identical (instance, seed, repeat) draws'} |")
        except DrawMismatch as e:
            lines.append(f"| {b} − {a} | refused: {e} | | |")
    lines.append("")
    for run in dict.fromkeys(r["run"] for r in table["rows"]):
        if run in made:
            p = made[run].get("provenance", {})
            r = spec["runs"][run]
            lines.append(f"- `{run}`: `python -m {CLIS[r['cli']]} {' '.join(r['args'])}` — commit "
                         f"{p.get('commit', '?')}{' (dirty)' if p.get('dirty') else ''}, {p.get('machine', '?')}, "
                         f"{p.get('date', '?')}")
    if missing:
        lines.append(f"- not yet run, so not shown: {', '.join(missing)}")
    return lines + [""]


def page(spec: dict) -> str:
    out = [spec["title"], "", *spec.get("intro", []), ""]
    for table in spec["tables"]:
        out += table_md(table, spec)
    out += spec.get("outro", [])
    return "\n".join(out).rstrip() + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m adapt.results_page", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--spec", type=Path, default=SPEC, help="the tables' declaration (default docs/results/tables.json)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results.md")
    ap.add_argument("--run", nargs="*", default=None, metavar="RUN",
                    help="first make the missing run folders (all, or the named ones) with their commands")
    args = ap.parse_args(argv)
    try:
        spec = json.loads(args.spec.read_text())
    except (OSError, json.JSONDecodeError) as e:
        print(f"error: {args.spec}: {e}", file=sys.stderr)
        return 2
    if args.run is not None:
        make_runs(spec, set(args.run) or None)
    args.out.write_text(page(spec))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
