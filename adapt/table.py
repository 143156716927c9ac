"""A results table like the paper's Table II: Single VLA, Initial Harness and Adapted Harness per
executor and suite, on the held-out test split.

    python -m adapt.table --out runs/table2                     # the four table-top executors, L1 and L2
    python -m adapt.table --suites arena-lh-l1 --executors arena-procedural-high --restarts 1 --budget 4

For every (suite, executor): ``evaluate`` of single-vla and initial (test split, --repeats), then
``adapt`` (offline agents, --restarts; the selected harness of each restart is tested on the test
split as the adapt CLI does). Each cell is a subprocess writing into its own folder, and a cell
whose results exist is not run again, so an interrupted table resumes (an adapted cell made with
other --restarts / --budget / --adapt-repeats / --repeats is refused, not reused). Writes ``table.json`` and
``table.md`` (SR mean ± SD over repeats, or over restarts for Adapted).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

EXECUTORS = ("arena-procedural-high", "arena-procedural-mid", "arena-procedural-low", "arena-tiny-vla")
SUITES = ("arena-lh-l1", "arena-lh-l2")


def _run(cmd: list[str], log: Path) -> float:
    t = time.perf_counter()
    with open(log, "w") as f:
        rc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=os.environ).returncode
    if rc != 0:
        raise SystemExit(f"failed ({rc}): {' '.join(cmd)}; see {log}")
    return time.perf_counter() - t


def cell(out: Path, suite: str, executor: str, args) -> dict:
    row = {"suite": suite, "executor": executor}
    base = out / suite / executor
    base.mkdir(parents=True, exist_ok=True)
    for harness in ("single-vla", "initial"):
        d = base / harness
        if not (d / "results.json").exists():
            _run([sys.executable, "-m", "adahvla_jax.evaluate", "--suite", suite, "--split", "test", "--harness", harness,
                  "--executor", executor, "--repeats", str(args.repeats), "--out", str(d), "--no-progress"],
                 base / f"{harness}.log")
        r = json.loads((d / "results.json").read_text())
        row[harness] = {"sr": r["success_rate"], "sd": r["success_rate_sd"], "wall_s": r["wall_seconds"],
                        "rollouts": r["n_rollouts"]}
    d = base / "adapted"
    if (d / "config.json").exists():  # a finished or resumable cell must have been made as asked
        made = json.loads((d / "config.json").read_text())["args"]
        asked = {"restarts": args.restarts, "budget": args.budget, "repeats": args.adapt_repeats,
                 "test_repeats": args.repeats}
        differ = {k: (made.get(k), v) for k, v in asked.items() if made.get(k) != v}
        if differ:
            said = ", ".join(f"{k}: {a} there, {b} asked" for k, (a, b) in differ.items())
            raise SystemExit(f"{d} was made with other settings ({said}); remove it or choose another --out")
    if not (d / "selected.json").exists():
        cmd = [sys.executable, "-m", "adahvla_jax.adapt", "--suite", suite, "--executor", executor,
               "--restarts", str(args.restarts), "--budget", str(args.budget), "--repeats", str(args.adapt_repeats),
               "--test-repeats", str(args.repeats), "--report-test-repeats", "0", "--out", str(d)]
        row["adapt_wall_s"] = _run(cmd, base / "adapt.log")
    sel = json.loads((d / "selected.json").read_text())
    row["adapted"] = {"sr": sel["success_rate"], "sd": sel["success_rate_sd"],
                      "chains": [r["revision_chain"] for r in sel["restarts"]]}
    return row


def markdown(rows: list[dict]) -> str:
    def f(c):
        return f"{100 * c['sr']:.1f} ± {100 * c['sd']:.1f}"
    lines = ["| suite | executor | Single VLA | Initial Harness | Adapted Harness | Single < Initial < Adapted |",
             "| --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        ok = r["single-vla"]["sr"] < r["initial"]["sr"] < r["adapted"]["sr"]
        lines.append(f"| {r['suite']} | {r['executor']} | {f(r['single-vla'])} | {f(r['initial'])} | "
                     f"{f(r['adapted'])} | {'yes' if ok else 'no'} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m adapt.table", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("runs/table2"))
    ap.add_argument("--suites", nargs="+", default=list(SUITES))
    ap.add_argument("--executors", nargs="+", default=list(EXECUTORS))
    ap.add_argument("--repeats", type=int, default=3, help="test repeats per instance")
    ap.add_argument("--restarts", type=int, default=3, help="adaptation restarts (paper: 3)")
    ap.add_argument("--budget", type=int, default=5, help="candidates per restart, initial included")
    ap.add_argument("--adapt-repeats", type=int, default=4,
                    help="adaptation-split repeats per instance (10 instances: 40 rollouts per candidate)")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for suite in args.suites:
        for ex in args.executors:
            print(f"{suite} / {ex} ...", flush=True)
            rows.append(cell(args.out, suite, ex, args))
            (args.out / "table.json").write_text(json.dumps({"rows": rows, "args": {k: str(v) for k, v in vars(args).items()}},
                                                            indent=1))
            (args.out / "table.md").write_text(markdown(rows))
            print(markdown(rows[-1:]).splitlines()[-1], flush=True)
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
