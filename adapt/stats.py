"""``python -m adapt.stats RUN ...``: each run's SR with its 95 % interval over instances and draws,
and each run's paired difference from the first (the functions: adahvla_jax.stats).

A RUN is a results.json, an evaluate run folder, or an adapt run folder (its restarts' selected
harnesses, each (instance, draw) pooled over the restarts: selected.json's "Adapted"). ``A+B+C``
pools runs the same way. Differences pair identical (instance, seed, repeat) draws; runs scored at
other draws are refused unless ``--independent`` compares them as independent draws of the same
instances. ``--power`` sizes an experiment from a pilot run (or a pilot pair on the same draws)."""

from __future__ import annotations

import json
from pathlib import Path

from adahvla_jax.stats import (DrawMismatch, bootstrap_sr, check_same_draws, independent_difference, paired_difference, pooled, power,
                               rows, variance_components)


def adapted(run: Path) -> dict:
    """{instance: {draw: success}} of an adapt run folder's selected harnesses, pooled over restarts."""
    found = []
    if (run / "selected.json").is_file() and json.loads((run / "selected.json").read_text()).get("design"):
        raise FileNotFoundError(f"{run} is a design run (--design): it holds no held-out rollouts")
    for sel in sorted(run.glob("restart_*/selected.json")):
        c = json.loads(sel.read_text())["candidate"]
        found.append(rows(json.loads((sel.parent / "test" / f"c{c:02d}" / "results.json").read_text())["per_instance"]))
    if not found:
        raise FileNotFoundError(f"{run} holds no restart_*/selected.json: not a finished adapt run")
    return pooled(found)


def load(p: Path) -> dict:
    if p.is_dir() and (p / "selected.json").is_file():
        return adapted(p)
    f = p / "results.json" if p.is_dir() else p
    if not f.is_file():
        raise FileNotFoundError(f"{f} is not a results.json (give a results.json, its folder or an adapt run folder)")
    return rows(json.loads(f.read_text())["per_instance"])


def _pct(x: float, sign: bool = False) -> str:
    return f"{100 * x:+.1f}" if sign else f"{100 * x:.1f}"


def print_power(vc: dict) -> None:
    print(f"pilot ({vc['pilot']}, {vc['n']} instances x {vc['draws']} draws): per-draw variance of a paired "
          f"difference {vc['within']:.3f}, between instances {vc['between']:.3f}")
    print("instances needed for 80 % power, two-sided 95 % (K > 1: Bonferroni over K candidates):")
    table = power(vc)
    ks = sorted({r["candidates"] for r in table})
    print(f"  {'D (points)':>10} {'draws':>6} " + " ".join(f"{'K=' + str(k):>7}" for k in ks))
    for d in sorted({r["diff"] for r in table}):
        for k in sorted({r["draws"] for r in table}):
            cells = {r["candidates"]: r["instances"] for r in table if r["diff"] == d and r["draws"] == k}
            print(f"  {100 * d:>10.0f} {k:>6} " + " ".join(f"{cells[c]:>7}" for c in ks))


def main(argv=None) -> int:
    """``python -m adapt.stats BASE/results.json OTHER/results.json ...``: each run's SR with its
    95 % interval over instances and draws, and each run's paired difference from the first."""
    import argparse
    ap = argparse.ArgumentParser(prog="python -m adapt.stats", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("results", nargs="+", type=Path,
                    help="results.json files, their run folders, or adapt run folders; A+B+C pools runs "
                         "draw by draw")
    ap.add_argument("--independent", action="store_true",
                    help="compare runs scored at other draws (e.g. disjoint seed sets) as independent draws of "
                         "the same instances, instead of refusing")
    ap.add_argument("--power", action="store_true",
                    help="from a pilot (one run with >= 2 draws per instance, or two runs on the same draws): "
                         "instances x draws needed to detect 2/5/10 points at 80 %% power, and to pick the best "
                         "of 15 candidates")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures as JSON here")
    args = ap.parse_args(argv)
    runs = []
    try:
        for p in args.results:
            parts = [p] if p.exists() or "+" not in str(p) else [Path(q) for q in str(p).split("+")]
            runs.append((str(p.parent) if p.is_file() else str(p), pooled([load(q) for q in parts])))
        doc: dict = {"runs": {}, "differences": {}}
        if args.power:
            if len(runs) > 2:
                raise ValueError("--power takes one pilot run or two runs on the same draws")
            vc = variance_components(runs[0][1], runs[1][1] if len(runs) == 2 else None)
            print_power(vc)
            doc["power"] = {"pilot": vc, "table": power(vc)}
        else:
            base_name, base = runs[0]
            if not args.independent:  # refuse before printing anything
                for name, row in runs[1:]:
                    check_same_draws(base, row, f"{base_name} and {name}")
            for name, row in runs:
                s = bootstrap_sr(row)
                doc["runs"][name] = s
                line = (f"{name}: SR {_pct(s['diff'])} % [{_pct(s['low'])}, {_pct(s['high'])}] over "
                        f"{s['n']} instances x {s['draws']} draws")
                if name != base_name:
                    d = (independent_difference(base, row) if args.independent else
                         paired_difference(base, row, what=f"{base_name} and {name}"))
                    doc["differences"][f"{name} - {base_name}"] = d
                    line += (f"; minus {base_name}: {_pct(d['diff'], True)} [{_pct(d['low'], True)}, "
                             f"{_pct(d['high'], True)}]{' (independent draws)' if args.independent else ''}")
                print(line)
    except (FileNotFoundError, ValueError) as e:  # DrawMismatch is a ValueError
        print(f"error: {e}", flush=True)
        return 2
    if args.json:
        args.json.write_text(json.dumps(doc, indent=1))
    return 0


__all__ = ["DrawMismatch", "adapted", "load", "main"]

if __name__ == "__main__":
    raise SystemExit(main())
