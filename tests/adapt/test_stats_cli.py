import json

from adahvla_jax.stats import bootstrap_sr
from adapt.stats import main


def _results(path, successes, seed=0):
    per = [{"instance_id": f"i{k}", "repeat": 0, "seed": seed, "metrics": {"success": bool(s)}}
           for k, s in enumerate(successes)]
    path.mkdir()
    (path / "results.json").write_text(json.dumps({"per_instance": per}))
    return path


def test_sr_interval_and_paired_differences_from_results_files(tmp_path, capsys):
    s = bootstrap_sr({f"i{k}": {(0, 0): float(k % 2)} for k in range(40)})
    assert s["diff"] == 0.5 and s["low"] < 0.5 < s["high"] and s["n"] == 40
    a = _results(tmp_path / "a", [0] * 40)
    b = _results(tmp_path / "b", [1] * 30 + [0] * 10)
    assert main([str(a), str(b)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert "SR 0.0 % [0.0, 0.0]" in out[0] and "SR 75.0 %" in out[1] and "minus" in out[1] and "+75.0" in out[1]
    assert main([str(tmp_path / "missing")]) == 2


def test_an_adapt_run_pools_its_restarts_selected_harnesses(tmp_path, capsys):
    run = tmp_path / "adapt"
    for k, (cand, successes) in enumerate([(3, [1] * 4), (5, [1, 1, 0, 0])]):
        rdir = run / f"restart_{k}"
        (rdir / "test").mkdir(parents=True)
        _results(rdir / "test" / f"c{cand:02d}", successes)
        _results(rdir / "test" / "c00", [0] * 4)  # another candidate's test results: not pooled
        (rdir / "selected.json").write_text(json.dumps({"candidate": cand}))
    (run / "selected.json").write_text("{}")
    base = _results(tmp_path / "initial", [0] * 4)
    assert main([str(base), str(run)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert "SR 75.0 %" in out[1] and "+75.0" in out[1]  # (1 + 1 + 0.5 + 0.5) / 4


def test_runs_joined_by_plus_are_pooled_instance_by_instance(tmp_path, capsys):
    a = _results(tmp_path / "a", [1, 1, 0, 0])
    b = _results(tmp_path / "b", [1, 0, 0, 0])
    base = _results(tmp_path / "base", [0] * 4)
    assert main([str(base), f"{a}+{b}"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[1].startswith(f"{a}+{b}: SR 37.5 %") and "+37.5" in out[1]  # (1 + 0.5 + 0 + 0) / 4
    other = _results(tmp_path / "other", [1] * 5)
    assert main([str(base), f"{a}+{other}"]) == 2
    assert "not scored on the same instances and draws" in capsys.readouterr().out


def test_runs_at_other_draws_are_refused_in_one_line_unless_independent(tmp_path, capsys):
    a = _results(tmp_path / "a", [1, 0] * 10, seed=0)
    b = _results(tmp_path / "b", [1, 0] * 10, seed=3)
    assert main([str(a), str(b)]) == 2
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and "other draws" in out[0] and "--independent" in out[0]
    assert main([str(a), str(b), "--independent"]) == 0
    assert "+0.0" in capsys.readouterr().out


def test_power_from_a_pilot_run(tmp_path, capsys):
    per = [{"instance_id": f"i{k}", "repeat": r, "seed": 0, "metrics": {"success": (k + r) % 3 != 0}}
           for k in range(30) for r in range(3)]
    (tmp_path / "p").mkdir()
    (tmp_path / "p" / "results.json").write_text(json.dumps({"per_instance": per}))
    assert main([str(tmp_path / "p"), "--power", "--json", str(tmp_path / "power.json")]) == 0
    table = json.loads((tmp_path / "power.json").read_text())["power"]["table"]
    need = {(r["diff"], r["draws"], r["candidates"]): r["instances"] for r in table}
    assert need[(0.05, 1, 1)] > need[(0.05, 3, 1)] > need[(0.05, 5, 1)]  # more draws, fewer instances
    assert need[(0.05, 3, 15)] > need[(0.05, 3, 1)] and need[(0.02, 3, 1)] > need[(0.10, 3, 1)]
