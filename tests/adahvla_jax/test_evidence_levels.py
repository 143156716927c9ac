"""Evidence size: a repeated frame is stored once and read back whole; --evidence decisions keeps no
frames, none writes nothing; no level changes a rollout; the evidence CLI's errors are one line;
what is derived from a file is kept while the file is the same one."""

from __future__ import annotations

import json
from types import SimpleNamespace

import msgpack
import numpy as np
import pytest

from adahvla_jax.evidence import EvidenceLog, main, read


def _write(tmp_path, level, frames):
    item = SimpleNamespace(key="c/abc/inst/s0/r0", digest="abc", instance={"id": "inst"}, repeat=0)
    log = EvidenceLog(tmp_path / level, [item], level)
    for R, rgb in enumerate(frames):
        log.decision(0, R, 0.5 * R, [0.0, 0.0, 0.0], rgb, {"query": "go", "stop": False})
    log.outcome(0, {"seed": 0, "status": "completed"}, np.zeros((3, 3)))
    return next((tmp_path / level / "evidence").glob("*.msgpack"))


def test_a_repeated_frame_is_stored_once_and_read_back_whole(tmp_path):
    rng = np.random.default_rng(0)
    a, b = (rng.integers(0, 255, (30, 40, 3), dtype=np.uint8) for _ in range(2))
    frames = [a, a, a, b, b, a]
    f = _write(tmp_path, "frames", frames)
    raw = msgpack.unpackb(f.read_bytes(), raw=False)["records"]
    assert [("frame_jpeg" in r, r.get("frame_same_as")) for r in raw] == [
        (True, None), (False, 0), (False, 0), (True, None), (False, 3), (True, None)]
    recs = read(f)["records"]
    assert recs[2]["frame_jpeg"] == recs[0]["frame_jpeg"] and recs[4]["frame_jpeg"] == recs[3]["frame_jpeg"]
    undeduped = sum(len(r["frame_jpeg"]) for r in recs)
    assert f.stat().st_size < 0.75 * undeduped
    d = _write(tmp_path, "decisions", frames)
    assert not any("frame_jpeg" in r for r in read(d)["records"]) and d.stat().st_size < f.stat().st_size / 3
    with pytest.raises(ValueError, match="known here: decisions, frames"):
        EvidenceLog(tmp_path, [], "all")


def test_no_level_changes_a_rollout(tmp_path):
    from dataclasses import replace

    from adahvla_jax.config import EnvConfig, EvalConfig, RolloutConfig
    from adahvla_jax.evaluate import evaluate
    from adahvla_jax.worlds import register_world
    register_world("tests.fake_world:WORLD")
    base = EvalConfig(env=EnvConfig(suite="fake-lh", backend="mjx"), rollout=RolloutConfig(repeats=1), limit=4)
    outs = {}
    for level in ("frames", "decisions", "none"):
        res = evaluate(replace(base, rollout=replace(base.rollout, evidence=level)), tmp_path / level, show_progress=False)
        outs[level] = [{k: o[k] for k in ("instance_id", "status", "decisions", "metrics")} for o in res["per_instance"]]
    assert outs["frames"] == outs["decisions"] == outs["none"]
    assert not (tmp_path / "none" / "evidence").exists() or not any((tmp_path / "none" / "evidence").iterdir())
    assert len(list((tmp_path / "decisions" / "evidence").glob("*.msgpack"))) == 4
    assert json.loads((tmp_path / "frames" / "results.json").read_text())["config"]["rollout"]["evidence"] == "frames"


@pytest.mark.parametrize("make, says", [
    (lambda p: p / "missing.msgpack", "no such file"),
    (lambda p: (p / "t.msgpack").write_text("not msgpack at all, just words") and p / "t.msgpack",
     "not an evidence file"),
    (lambda p: (p / "m.msgpack").write_bytes(msgpack.packb([1, 2])) and p / "m.msgpack", "not a rollout's evidence"),
])
def test_the_evidence_cli_errors_are_one_line(tmp_path, capsys, make, says):
    assert main([str(make(tmp_path)), "--out", str(tmp_path / "s.png")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and says in err[0]


def test_the_evidence_keeps_what_the_harness_was_told(tmp_path):
    """Each ask's reply flags beside the ask (not its free text), and the executor's true/false
    feedback the harness observed, at every decision: what the analysis reads the VLA's reports
    and the reasoner's verdicts from."""
    from adahvla_jax.config import EnvConfig, EvalConfig, RolloutConfig
    from adahvla_jax.evaluate import evaluate
    from adahvla_jax.worlds import register_world
    register_world("tests.fake_world:WORLD")
    cfg = EvalConfig(env=EnvConfig(suite="fake-lh", backend="mjx"), rollout=RolloutConfig(repeats=1, evidence="decisions"),
                     limit=2)
    evaluate(cfg, tmp_path, show_progress=False)
    shapes = {"goal_status": {"reached", "visible", "direction"}, "task_status": {"complete"}, "plan": {"goals"}}
    n = 0
    for f in (tmp_path / "evidence").glob("*.msgpack"):
        for rec in read(f)["records"]:
            if "handoff" not in rec:
                continue
            assert all(isinstance(v, bool) for v in rec["feedback"].values()) and "stopped" in rec["feedback"]
            for (kind, *_), reply in zip(rec.get("asks", []), rec.get("replies", []), strict=True):
                assert set(reply) == shapes[kind]
                n += 1
    assert n > 0


def test_derived_is_computed_once_per_written_file_and_again_after_a_rewrite(tmp_path, monkeypatch):
    from adahvla_jax import evidence
    calls = []

    def count(doc):
        calls.append(doc["key"])
        return len(doc["records"])
    frame = np.zeros((30, 40, 3), np.uint8)
    f = _write(tmp_path, "frames", [frame] * 3)
    assert evidence.derived(f, count) == evidence.derived(f, count) == 3 and len(calls) == 1
    f2 = _write(tmp_path, "frames", [frame] * 5)  # the same rollout written again (os.replace)
    assert f2 == f and evidence.derived(f, count) == 5 and len(calls) == 2
    monkeypatch.setattr(evidence, "DERIVED_FILES", 1)  # the oldest result goes first
    g = _write(tmp_path, "decisions", [frame] * 2)
    assert evidence.derived(g, count) == 2 and evidence.derived(f, count) == 5 and len(calls) == 4
