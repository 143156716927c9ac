"""report.html explains each candidate (hypothesis, diff, race interval and verdict, the decisive
boundary's frames of parent and child), lists only sibling runs of the same suite and budget by
their flags, draws no empty plot; and a real browser (headless Chromium) renders its sections."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from adahvla_jax.evidence import EvidenceLog
from adapt.report import write_report

SRC = "API_VERSION = 1\nconfirm_boundaries = 1  # answers before a goal advances\n\ndef step(s, obs, r):\n    return s\n"
ARGS = {"suite": "navila-lh", "budget": 4, "seed": 0, "no_graph": False, "select": "priority", "out": "x"}


def _evidence(folder, cand, iid, colours, queries):
    item = SimpleNamespace(key=f"r0{cand}/abc/{iid}/s0/r0", digest="abc", instance={"id": iid}, repeat=0)
    log = EvidenceLog(folder, [item])
    for R, (c, q) in enumerate(zip(colours, queries)):
        log.decision(0, R, 1.5 * R, [0, 0, 0], np.full((30, 40, 3), c, np.uint8),
                     {"query": q, "progress": "hold", "mode": "execute", "mechanisms": []})
    log.outcome(0, {"seed": 0}, np.zeros((2, 3)))


def _node(i, parent, sr, **kw):
    return {"index": i, "parent": parent, "status": "evaluated", "depth": 0 if parent is None else 1,
            "source": f"candidates/c{i:02d}.py", "adapt": {"success_rate": sr}, "revision": kw.pop("revision", None),
            "hypothesis": kw.pop("hypothesis", None), "assessment": kw.pop("assessment", None), **kw}


def make_run(root, name="run", budget=4, **flags):
    out = root / name
    r = out / "restart_0"
    (r / "candidates").mkdir(parents=True)
    (r / "candidates" / "c00.py").write_text(SRC)
    (r / "candidates" / "c01.py").write_text(SRC.replace("= 1  #", "= 2  #"))
    hyp = {"hypothesis": "the advance came too early", "mechanism": "progress", "signature": "lost_after_advance",
           "falsifier": "no change where the tag is logged", "evidence": [{"rollout": "r0c00/abc/nav-7/s0/r0",
                                                                          "request_ids": [3, 4]}]}
    assessment = {"verdict": "falsified", "race": "futile", "n": 24, "n_gated": 23, "claimed_families": ["progress"],
                  "moved_families": {"progress": 23}, "child_successes": 17, "parent_successes": 21}
    nodes = [_node(0, None, 0.875), _node(1, 0, 0.708, revision="confirm_boundaries=2", hypothesis=hyp,
                                          assessment=assessment, predicted_effect="advances wait for two answers",
                                          race=[{"n": 24, "draws": 1, "diff": -0.1667, "low": -0.375, "high": 0.0,
                                                 "call": "futile"}])]
    (r / "graph.json").write_text(json.dumps({"nodes": nodes, "selected": 0, "done": True}))
    red, grey = (220, 30, 30), (128, 128, 128)
    _evidence(r / "adapt" / "c00", "c00", "nav-7", [grey, red, red, grey], ["go", "go", "advance to the door", "door"])
    _evidence(r / "adapt" / "c01", "c01", "nav-7", [grey, red, red, red], ["go", "go", "hold: look again", "go"])
    for c, ok, div in (("c00", True, None), ("c01", False, {"R": 2, "family": "progress", "child_tags": ["p"],
                                                            "diff": {"progress": ["advance", "hold"]}})):
        (r / "adapt" / c / "results.json").write_text(json.dumps({"per_instance": [
            {"instance_id": "nav-7", "seed": 0, "repeat": 0, "metrics": {"success": ok}, "divergence": div}]}))
    (out / "config.json").write_text(json.dumps({"args": {**ARGS, "budget": budget, **flags}}))
    (out / "selected.json").write_text(json.dumps({"success_rate": 0.85, "success_rate_sd": 0.0, "suite": "navila-lh",
                                                   "restarts": [{"restart": 0, "candidate": 0, "revision_chain": [],
                                                                 "adapt_success_rate": 0.875, "success_rate": 0.85}]}))
    return out


def test_a_candidate_is_explained_and_only_comparable_siblings_are_listed(tmp_path):
    out = make_run(tmp_path)
    make_run(tmp_path, "ablation", no_graph=True)
    make_run(tmp_path, "bigger", budget=16)  # another budget: not a sibling
    (tmp_path / "unrelated").mkdir()
    page = write_report(out).read_text()
    assert "the advance came too early" in page and "nav-7 at R_3, R_4" in page
    assert "<span class='del'>-confirm_boundaries = 1" in page and "<span class='add'>+confirm_boundaries = 2" in page
    assert "verdict: falsified" in page and "-16.7 [-37.5, +0.0]" in page and "points" in page
    assert "Decisive boundary: <b>R_2</b> of nav-7" in page and "the parent succeeded, the child failed" in page
    assert len(re.findall(r"<figure class='at'><img", page)) == 2  # R_2 framed, parent's and child's
    assert "hold: look again" in page and "advance to the door" in page
    side = page[page.index("Runs side by side"):].split("</table>")[0]
    assert "ablation</td><td>--no-graph" in side and "run</td><td>this run" in side
    assert "bigger" not in side and "unrelated" not in side
    assert "Test SR per candidate" not in page and not (out / "fig3_test_sr.png").exists()  # no empty plot
    verdict = page[page.index("Verdict"):page.index("Decisive boundary")].replace("95 % interval", "")
    assert "%" not in verdict  # a difference of 0-1 values is in points, never labelled %


def test_a_run_alone_has_no_side_by_side_table(tmp_path):
    assert "Runs side by side" not in write_report(make_run(tmp_path)).read_text()


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.skipif(CHROMIUM is None, reason="headless Chromium is not installed (Debian: apt-get install chromium)")
def test_a_real_browser_renders_the_report(tmp_path):
    page = write_report(make_run(tmp_path))
    base = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--no-first-run",
            f"--user-data-dir={tmp_path / 'profile'}"]
    dom = subprocess.run(base + ["--dump-dom", page.as_uri()], capture_output=True, text=True, timeout=60).stdout
    for section in ("Hypothesis", "Diff against the parent", "Verdict", "Decisive boundary",
                    "restart_0: candidates, why and what they did"):
        assert f">{section}</h" in dom
    assert dom.count("data:image/jpeg;base64,") == 6  # R_1..R_3, parent and child
    shot = tmp_path / "shot.png"
    subprocess.run(base + ["--window-size=1100,1800", f"--screenshot={shot}", page.as_uri()],
                   capture_output=True, timeout=60)
    img = cv2.imread(str(shot))
    assert img is not None and img.shape[:2] == (1800, 1100)
    b, g, r = (img[..., k].astype(int) for k in range(3))
    assert ((abs(r - 209) < 30) & (abs(g - 36) < 30) & (abs(b - 47) < 30)).sum() > 500  # the decisive frames' border
    assert ((r > 200) & (g < 60) & (b < 60)).sum() > 2000  # the red frames themselves, decoded and drawn
