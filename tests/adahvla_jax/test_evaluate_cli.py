import json

import cv2
import numpy as np
import pytest

from adahvla_jax import evaluate
from adahvla_jax.evidence import read


def test_evaluate_writes_results_evidence_and_plot(tmp_path, capsys):
    out = tmp_path / "run"
    rc = evaluate.main(["--split", "adapt", "--harness", "initial", "--repeats", "2", "--limit", "2",
                        "--max-decisions", "6", "--camera", "16x12", "--out", str(out), "--no-progress"])
    assert rc == 0
    res = json.loads((out / "results.json").read_text())
    assert 0.0 <= res["success_rate"] <= 1.0 and "success_rate_sd" in res
    for k in ("spl", "navigation_error", "oracle_success", "path_length", "per_repeat", "per_instance"):
        assert k in res
    assert len(res["per_repeat"]) == 2 and len(res["per_instance"]) == 4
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


def test_bad_input_is_a_clear_error(tmp_path, capsys):
    assert evaluate.main(["--split", "nope", "--no-progress"]) == 2
    assert "unknown split 'nope'" in capsys.readouterr().err
    assert evaluate.main(["--harness", str(tmp_path / "missing.py"), "--no-progress"]) == 2
    assert evaluate.main(["--ablate", "no-such-thing", "--limit", "1", "--no-progress"]) == 2
    with pytest.raises(SystemExit):
        evaluate.main(["--camera", "big", "--no-progress"])
