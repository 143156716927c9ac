"""selected.json's reference rows pair Adapted with Initial (and the rest) on identical draws: a
run whose repeats differ gives the difference over all repeats, and rows scored at other draws
are refused with the reason, never truncated to the draws they share."""

import json
from types import SimpleNamespace

from adapt.cli import _reference, held_out_draws


def _write(folder, successes):
    """successes[instance][repeat] -> a results.json with those draws (seed 0)."""
    per = [{"instance_id": f"i{i}", "seed": 0, "repeat": r, "metrics": {"success": bool(s)}}
           for i, row in enumerate(successes) for r, s in enumerate(row)]
    folder.mkdir(parents=True)
    (folder / "results.json").write_text(json.dumps({"per_instance": per}))


def _run(tmp_path, initial, adapted):
    rdir = tmp_path / "restart_0"
    _write(rdir / "test" / "c00", initial)
    _write(rdir / "test" / "c03", adapted)
    return [SimpleNamespace(rdir=rdir)], [{"index": 3}]


def test_adapted_minus_initial_pairs_every_repeat(tmp_path):
    # repeat 0 alike; repeats 1 and 2: Adapted solves what Initial does not
    initial = [[1, 0, 0]] * 10
    adapted = [[1, 1, 1]] * 10
    ref = _reference(tmp_path, *_run(tmp_path, initial, adapted))
    d = ref["differences"]["Adapted - Initial"]
    assert abs(d["diff"] - 2 / 3) < 1e-9 and d["draws"] == 3 and d["excludes_zero"]
    assert ref["success_rate"]["Initial"]["draws"] == 3


def test_rows_at_other_draws_are_refused_not_truncated(tmp_path):
    ref = _reference(tmp_path, *_run(tmp_path, [[1]] * 10, [[1, 1, 1]] * 10))
    refused = ref["differences"]["Adapted - Initial"]
    assert "refused" in refused and "other draws" in refused["refused"]


def test_the_tables_draws_are_the_test_seeds_by_the_test_repeats():
    args = SimpleNamespace(test_seeds=(4, 5), seed=0, test_repeats=2)
    assert held_out_draws(args) == [(4, 0), (4, 1), (5, 0), (5, 1)]
    assert held_out_draws(SimpleNamespace(test_seeds=(), seed=7, test_repeats=1)) == [(7, 0)]
