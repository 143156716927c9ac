"""The run folder of ``python -m adahvla_jax.adapt`` across runs: what config.json keeps of the
arguments, reading them back for ``--resume``, saying where a resumed run goes on, and refusing to
mix two runs with other arguments in one folder."""

from __future__ import annotations

import json
from pathlib import Path


def saved_args(args) -> dict:
    """The arguments as config.json keeps them (and --resume reads them back)."""
    return {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}


def where_it_resumes(out: Path) -> str:
    """One line: what an interrupted run folder already holds, per restart."""
    parts = []
    for g in sorted(out.glob("restart_*/graph.json")):
        try:
            doc = json.loads(g.read_text())
        except ValueError:
            continue
        nodes = doc.get("nodes", [])
        scored = sum(1 for n in nodes if n.get("adapt"))
        state = "done" if doc.get("done") else f"{len(nodes)} candidate(s), {scored} scored"
        parts.append(f"{g.parent.name}: {state}")
    sel = out / "selected.json"
    tested = ("selected (a design run: no test)" if sel.exists() and json.loads(sel.read_text()).get("design")
              else "test rows scored" if sel.exists() else "no test yet")
    return f"resuming {out}: " + ("; ".join(parts) or "no candidate yet") + f"; {tested}"


def _resume_args(ap, folder: Path):
    cfg_file = folder / "config.json"
    if not cfg_file.exists():
        raise ValueError(f"{folder} holds no config.json; nothing to resume")
    saved = json.loads(cfg_file.read_text())["args"]
    saved.update(out=str(folder), resume=None)
    saved.setdefault("reasoner", "oracle")  # a run from before --reasoner had the oracle (then: grounded)
    args = ap.parse_args([])
    for k, v in saved.items():
        setattr(args, k, Path(v) if k in ("out", "memory") and v not in (None, "None") else
                (None if v == "None" else v))
    return args


def _check_earlier_run(args) -> None:
    """A folder that already holds a run is continued only with --resume, or with the same arguments
    (then it says so); other arguments would mix two runs in one folder."""
    cfg_file = Path(args.out) / "config.json"
    if not cfg_file.exists():
        return
    try:
        saved = json.loads(cfg_file.read_text())["args"]
    except (ValueError, KeyError):
        raise ValueError(f"{args.out} holds an unreadable config.json; choose another --out") from None
    mine = json.loads(json.dumps(saved_args(args)))  # tuples as lists, as config.json has them
    differ = sorted(k for k in mine if k not in ("out", "resume", "jax_cache") and k in saved and saved[k] != mine[k])
    if differ:
        raise ValueError(f"{args.out} already holds a run with other arguments ({', '.join(differ[:4])}); continue it "
                         f"with `python -m adahvla_jax.adapt --resume {args.out}`, or choose another --out")
    print(f"note: {args.out} already holds a run with these arguments; going on with it (as --resume)", flush=True)
