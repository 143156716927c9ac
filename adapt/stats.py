"""``python -m adapt.stats RUN ...``: each run's SR with its 95 % bootstrap interval over the test
instances and each run's paired difference from the first (the functions: adahvla_jax.stats). A RUN
is a results.json, an evaluate run folder, or an adapt run folder: its restarts' selected harnesses,
each instance's success pooled over the restarts (selected.json's "Adapted"). ``A+B+C`` pools runs
the same way: each instance's success averaged over A, B and C (restarts evaluated one by one)."""

from __future__ import annotations

from adahvla_jax.stats import (RESAMPLES, SEED, bootstrap_sr, paired_bootstrap, per_instance, pooled,  # noqa: F401
                               wilson)


def adapted(run) -> dict:
    """instance -> success of an adapt run folder's selected harnesses, averaged over repeats, then
    over the restarts (as selected.json's reference row "Adapted")."""
    import json
    rows = []
    for sel in sorted(run.glob("restart_*/selected.json")):
        c = json.loads(sel.read_text())["candidate"]
        rows.append(per_instance(json.loads((sel.parent / "test" / f"c{c:02d}" / "results.json").read_text())
                                 ["per_instance"]))
    if not rows:
        raise FileNotFoundError(f"{run} holds no restart_*/selected.json: not a finished adapt run")
    return pooled(rows)


def main(argv=None) -> int:
    """``python -m adapt.stats BASE/results.json OTHER/results.json ...``: each run's SR with its
    95 % bootstrap interval over test instances, and each run's paired difference from the first."""
    import argparse
    import json
    from pathlib import Path
    ap = argparse.ArgumentParser(prog="python -m adapt.stats", description=main.__doc__)
    ap.add_argument("results", nargs="+", type=Path,
                    help="results.json files, their run folders, or adapt run folders; A+B+C pools runs "
                         "instance by instance")
    args = ap.parse_args(argv)

    def load(p: Path) -> dict:
        if p.is_dir() and (p / "selected.json").is_file():
            return adapted(p)
        f = p / "results.json" if p.is_dir() else p
        if not f.is_file():
            raise FileNotFoundError(f"{f} is not a results.json")
        return per_instance(json.loads(f.read_text())["per_instance"])
    runs = []
    for p in args.results:
        parts = [p] if p.exists() or "+" not in str(p) else [Path(q) for q in str(p).split("+")]
        try:
            inst = pooled([load(q) for q in parts])
        except FileNotFoundError as e:
            print(f"error: {e}", flush=True)
            return 2
        except ValueError as e:
            print(f"error: {p}: {e}", flush=True)
            return 2
        runs.append((str(p.parent) if p.is_file() else str(p), inst))
    base_name, base = runs[0]
    for name, inst in runs:
        s = bootstrap_sr(inst)
        line = f"{name}: SR {100 * s['diff']:.1f} % [{100 * s['low']:.1f}, {100 * s['high']:.1f}] over {s['n']} instances"
        if name != base_name:
            d = paired_bootstrap(base, inst)
            line += f"; minus {base_name}: {100 * d['diff']:+.1f} [{100 * d['low']:+.1f}, {100 * d['high']:+.1f}]"
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
