import json

import cv2
import numpy as np
import pytest

from adahvla_jax import cli
from adahvla_jax.evidence import read


def test_evaluate_writes_results_evidence_and_plot(tmp_path, capsys):
    out = tmp_path / "run"
    rc = cli.main(["--split", "adapt", "--harness", "initial", "--repeats", "2", "--limit", "2",
                        "--max-decisions", "6", "--camera", "16x12", "--out", str(out), "--no-progress"])
    assert rc == 0
    res = json.loads((out / "results.json").read_text())
    assert 0.0 <= res["success_rate"] <= 1.0 and "success_rate_sd" in res
    for k in ("spl", "navigation_error", "oracle_success", "path_length", "per_draw", "per_instance"):
        assert k in res
    assert len(res["per_draw"]) == 2 and len(res["per_instance"]) == 4
    assert res["config"]["env"]["width"] == 16 and res["config"]["rollout"]["repeats"] == 2
    files = sorted((out / "evidence").glob("*.msgpack"))
    assert len(files) == 4
    doc = read(files[0])
    assert doc["harness_digest"] == res["harness_digest"]
    assert [r["R"] for r in doc["records"]] == list(range(len(doc["records"])))
    rec = doc["records"][0]
    img = cv2.imdecode(np.frombuffer(rec["frame_jpeg"], np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (12, 16, 3)
    assert rec["handoff"]["query"] and len(rec["vla_actions"]) == 3
    assert (out / "trajectories.png").stat().st_size > 1000
    assert "SR (%)" in capsys.readouterr().out


@pytest.mark.parametrize("args, says", [
    (["--split", "nope"], "unknown split 'nope'"),
    (["--harness", "missing.py"], "harness file missing.py does not exist"),
    (["--harness", "harness"], "is a folder"),
    (["--harness", "harness/revisions"], "is a folder"),
    (["--ablate", "no-such-thing"], "unknown ablation 'no-such-thing'"),
    (["--executor", "no-such-vla"], "unknown executor (or module:attr) 'no-such-vla'"),
    (["--suite", "no-such-suite"], "unknown suite 'no-such-suite'; known: "),
    (["--reasoner", "no-such-reasoner"], "unknown reasoner for the navigation world 'no-such-reasoner'"),
])
def test_bad_input_is_one_clear_line(args, says, capsys):
    assert cli.main([*args, "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert says in err and err.count("\n") == 1 and "Traceback" not in err


@pytest.mark.parametrize("args", [["--repeats", "0"], ["--repeats", "-1"], ["--camera", "big"], ["--max-decisions", "0"]])
def test_bad_numbers_are_rejected_by_the_parser(args, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main([*args, "--no-progress"])
    assert e.value.code == 2 and "Traceback" not in capsys.readouterr().err


def test_an_unusable_out_folder_is_refused_before_any_rollout(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert cli.main(["--out", str(f), "--no-progress"]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if not __import__("os").access(ro, __import__("os").W_OK):  # root writes anywhere
            assert cli.main(["--out", str(ro / "run"), "--no-progress"]) == 2
            assert "not writable" in capsys.readouterr().err
    finally:
        ro.chmod(0o700)
