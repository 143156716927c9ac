"""adapt.table resumes finished cells, but never reuses an adapted cell made with other settings."""

import json
from types import SimpleNamespace

import pytest

from adapt import table


def _cell(tmp_path, repeats):
    base = tmp_path / "arena-lh-l1" / "arena-procedural-high"
    for h in ("single-vla", "initial"):
        (base / h).mkdir(parents=True)
        (base / h / "results.json").write_text(json.dumps(
            {"success_rate": 0.5, "success_rate_sd": 0.1, "wall_seconds": 1.0, "n_rollouts": 120}))
    (base / "adapted").mkdir()
    (base / "adapted" / "config.json").write_text(json.dumps(
        {"args": {"restarts": 3, "budget": 5, "repeats": repeats, "test_repeats": 3}}))
    (base / "adapted" / "selected.json").write_text(json.dumps(
        {"success_rate": 0.6, "success_rate_sd": 0.0, "restarts": [{"revision_chain": []}]}))


def test_finished_cell_is_reused_when_made_as_asked(tmp_path):
    _cell(tmp_path, repeats=4)
    args = SimpleNamespace(restarts=3, budget=5, adapt_repeats=4, repeats=3)
    row = table.cell(tmp_path, "arena-lh-l1", "arena-procedural-high", args)
    assert row["adapted"]["sr"] == 0.6 and row["initial"]["sr"] == 0.5


def test_cell_made_with_other_settings_is_refused(tmp_path):
    _cell(tmp_path, repeats=2)
    args = SimpleNamespace(restarts=3, budget=5, adapt_repeats=4, repeats=3)
    with pytest.raises(SystemExit, match="repeats: 2 there, 4 asked"):
        table.cell(tmp_path, "arena-lh-l1", "arena-procedural-high", args)
