"""The results page's compact run folders name no folder of the machine that made them, and a
table is built from them with its interval and pairing."""

import json

from adapt import results_page


def test_compact_stores_the_harness_path_relative_to_its_checkout(tmp_path):
    checkout = tmp_path / "checkout"
    (checkout / "harness" / "revisions").mkdir(parents=True)
    (checkout / "pyproject.toml").write_text("")
    run = tmp_path / "run"
    run.mkdir()
    per = [{"instance_id": f"i{k}", "seed": s, "repeat": 0, "metrics": {"success": (k + s) % 2 == 0}}
           for k in range(6) for s in (0, 1, 2)]
    (run / "results.json").write_text(json.dumps({
        "harness_path": str(checkout / "harness" / "revisions" / "initial_nav.py"), "per_instance": per}))
    results_page.compact(run, tmp_path / "stored")
    doc = json.loads((tmp_path / "stored" / "results.json").read_text())
    assert doc["harness_path"] == "harness/revisions/initial_nav.py" and doc["per_instance"] == per
    assert results_page.repo_relative("harness/x.py") == "harness/x.py"


def test_a_table_row_carries_its_interval_and_seeds(tmp_path, monkeypatch):
    stored = tmp_path / "stored"
    for name, succ in (("a", 0), ("b", 1)):
        (stored / name).mkdir(parents=True)
        per = [{"instance_id": f"i{k}", "seed": s, "repeat": 0, "metrics": {"success": bool(succ or k % 2)}}
               for k in range(8) for s in (0, 1, 2)]
        (stored / name / "results.json").write_text(json.dumps({"per_instance": per, "provenance": {}}))
    monkeypatch.setattr(results_page, "STORE", stored)
    spec = {"runs": {"a": {"cli": "evaluate", "args": []}, "b": {"cli": "evaluate", "args": []}}}
    table = {"title": "t", "rows": [{"label": "A", "run": "a"}, {"label": "B", "run": "b"}], "pairs": [["A", "B"]]}
    md = "\n".join(results_page.table_md(table, spec))
    assert "| A | 50.0 [" in md and "| 8 x 3 | 0,1,2 |" in md and "| B − A | +50.0 [" in md
