"""Fork on divergence (adahvla_jax.follow): a child that follows its parent's rollout until it
decides otherwise comes out, outcome, attribution and evidence alike, exactly as when it is rolled
out in full beside its shadow; and only the rows that woke were stepped."""

from pathlib import Path

import numpy as np
import pytest

from adahvla_jax.config import EnvConfig, EvalConfig, RolloutConfig
from adahvla_jax.engine import Item
from adahvla_jax.evaluate import build_run
from adahvla_jax.evidence import read
from adahvla_jax.follow import with_bases
from adahvla_jax.local_pool import shares_of

REVISIONS = Path(__file__).resolve().parents[2] / "harness" / "revisions"


def _children(src: str, knob: str, other: str) -> dict:
    assert knob in src and "    R = obs.request_id\n" in src
    return {
        "same": src + "\n# a comment: the same behaviour\n",  # never acts: no physics at all
        "knob": src.replace(knob, other),  # acts where that parameter first matters
        # fails at R_5, wherever it is by then (dormant or not): only its own rollout
        "breaks": src.replace("    R = obs.request_id\n",
                              "    R = obs.request_id\n    if R == 5:\n        raise RuntimeError('broken at R_5')\n"),
    }


def _on_and_off(tmp, suite, parent, children, limit, records=None, after=lambda follow: None):
    """The children scored beside their parent's shadow with following (and replaying) off, then
    on: {follow: (output folders, results)}, after checking both come out the same; ``after(follow)``
    runs after each. With ``records`` (the parent's run folder) the parent is not in the batch and
    its recorded rollouts are replayed."""
    paths = {} if records else {"parent": parent}
    for name, src in children.items():
        paths[name] = tmp / f"{name}.py"
        paths[name].write_text(src)
    runs = {}
    for follow in (False, True):
        cfg = EvalConfig(env=EnvConfig(suite=suite), split="adapt", limit=limit,
                         rollout=RolloutConfig(repeats=1, local_processes=1, follow=follow))
        outs = {k: tmp / ("on" if follow else "off") / k for k in paths}
        runs[follow] = outs, build_run(cfg).score(
            paths, outs, show_progress=False, shadows={k: parent for k in children},
            shadow_records={k: records for k in children} if records else None)
        after(follow)
    _same(runs[True][1], runs[False][1], runs[True][0], runs[False][0])
    return runs


def _same(a: dict, b: dict, outs_a: dict, outs_b: dict) -> None:
    for name in b:
        strip = lambda rs: [{k: v for k, v in o.items() if k != "followed"} for o in rs]  # noqa: E731
        assert strip(a[name]["per_instance"]) == strip(b[name]["per_instance"]), name
        fa = sorted((outs_a[name] / "evidence").glob("*.msgpack"))
        fb = sorted((outs_b[name] / "evidence").glob("*.msgpack"))
        assert [f.name for f in fa] == [f.name for f in fb] and fa
        for x, y in zip(fa, fb):
            dx, dy = read(x), read(y)
            dx["outcome"].pop("followed"), dy["outcome"].pop("followed")
            assert dx == dy, (name, x.name)


def test_navigation_children_follow_their_parent_and_come_out_the_same(tmp_path):
    parent = REVISIONS / "initial_nav.py"
    kids = _children(parent.read_text(), "confirm_stop: int = 2", "confirm_stop: int = 1")
    runs = _on_and_off(tmp_path, "navila-lh", parent, kids, 6)
    on, off = runs[True], runs[False]
    per = {k: on[1][k]["per_instance"] for k in kids}
    assert all(o["divergence"] == {} and o["decisions"] - 1 <= o["followed"] and o["decisions"] > 5 for o in per["same"])  # stepped at most once: to stop
    assert any(o["divergence"] for o in per["knob"])  # it acted somewhere ...
    assert all(o["followed"] <= (o["divergence"] or {}).get("R", o["decisions"]) for o in per["knob"])  # ... and woke by then
    assert any(0 < o["followed"] < o["decisions"] for o in per["knob"])
    assert all(o["followed"] == 5 for o in per["breaks"])  # followed R_0..R_4, woke to fail at R_5
    assert all(o["followed"] == 0 for k in off[1] for o in off[1][k]["per_instance"])
    assert all(o["status"] == "failed" and "R_5" in o["reason"] for o in per["breaks"])


def test_table_top_children_follow_their_parent_and_come_out_the_same(tmp_path):
    parent = REVISIONS / "initial_arm.py"
    kids = _children(parent.read_text(), "max_retries: int = 3", "max_retries: int = 1")
    _on_and_off(tmp_path, "arena-lh-l1", parent, kids, 4)


def _item(key, digest, iid, shadow=None):
    return Item(key, digest, {"id": iid}, 0, {}, 0, None, shadow)


def test_a_base_is_the_parents_own_rollout_on_the_same_draw():
    items = [_item("c/a", "C", "a", "P"), _item("p/a", "P", "a", "Q"), _item("c/b", "C", "b", "P"),
             _item("q/a", "Q", "a")]
    out, names = with_bases(items, ["c", "p", "c", "q"])
    by = {it.key: it for it in out}
    assert by["c/a"].base == "p/a"  # the parent's rollout on that draw ...
    assert by["p/a"].base is None  # ... which then follows nothing itself, though its parent is here
    assert by["c/b"].base is None  # no rollout of the parent on b: it runs beside its shadow
    assert [it.key for it in out][:2] == ["p/a", "c/a"]  # a base's children right after it ...
    assert dict(zip([it.key for it in out], names)) == {"c/a": "c", "p/a": "p", "c/b": "c", "q/a": "q"}  # ... names alike
    for share in shares_of(out, 2):  # a child and its base in one local process
        keys = {out[k].key for k in share}
        assert all(out[k].base in keys for k in share if out[k].base)
    unshadowed = [_item("s/a", "S", "a"), _item("i/a", "I", "a"), _item("s/b", "S", "b")]
    by = {it.key: it for it in with_bases(unshadowed, ["s", "i", "s"], {"s": "I"})[0]}
    assert (by["s/a"].base, by["i/a"].base, by["s/b"].base) == ("i/a", None, None)  # named: followed where it is


def test_a_selected_harness_follows_the_initial_harness_without_a_shadow(tmp_path):
    parent = REVISIONS / "initial_nav.py"
    kids = _children(parent.read_text(), "confirm_stop: int = 2", "confirm_stop: int = 1")
    paths = {"initial": parent, **{k: tmp_path / f"{k}.py" for k in ("same", "knob")}}
    for k in ("same", "knob"):
        paths[k].write_text(kids[k])
    runs = {}
    for follow in (False, True):
        cfg = EvalConfig(env=EnvConfig(suite="navila-lh"), split="adapt", limit=6,
                         rollout=RolloutConfig(repeats=1, local_processes=1, follow=follow))
        outs = {k: tmp_path / str(follow) / k for k in paths}
        runs[follow] = outs, build_run(cfg).score(paths, outs, show_progress=False,
                                                  follow={"same": "initial", "knob": "initial"})
    _same(runs[True][1], runs[False][1], runs[True][0], runs[False][0])
    per = runs[True][1]["same"]["per_instance"]
    assert all(o["divergence"] is None and o["decisions"] - 1 <= o["followed"] for o in per)  # no shadow, no physics
    knob, initial = (runs[True][1][k]["per_instance"] for k in ("knob", "initial"))
    stops = {o["instance_id"]: o["decisions"] for o in initial}
    assert any(k["decisions"] != stops[k["instance_id"]] for k in knob)  # it stops elsewhere ...
    assert all(k["followed"] == k["decisions"] - 1 for k in knob)  # ... woken there, by its own stop


def test_a_parents_recorded_rollout_is_replayed_as_the_shadow(tmp_path, monkeypatch):
    from adahvla_jax.attribution import SHADOW
    from harness.sandbox import HarnessPool
    parent = REVISIONS / "initial_nav.py"
    src = parent.read_text()
    kids = {**_children(src, "confirm_stop: int = 2", "confirm_stop: int = 1"),
            "asks": src.replace("recent_frames: int = 3", "recent_frames: int = 0")}  # other frames, same decisions at first
    shadow_steps = []
    step = HarnessPool.step
    monkeypatch.setattr(HarnessPool, "step", lambda self, calls, serve: (
        shadow_steps.extend(c[0] for c in calls if c[0].endswith(SHADOW)), step(self, calls, serve))[1])
    cfg = EvalConfig(env=EnvConfig(suite="navila-lh"), split="adapt", limit=6,
                     rollout=RolloutConfig(repeats=1, local_processes=1))
    build_run(cfg).score({"parent": parent}, {"parent": tmp_path / "parent"}, show_progress=False)
    stepped = {}

    def count(follow):
        stepped[follow] = len(shadow_steps)
        shadow_steps.clear()
    shadow_steps.clear()
    runs = _on_and_off(tmp_path, "navila-lh", parent, kids, 6, records=tmp_path / "parent", after=count)
    assert stepped[False] and not stepped[True]  # replayed: no shadow stepped at all
    on = runs[True][1]
    divs = [o["divergence"] for o in on["asks"]["per_instance"]]
    assert any(d and "asks" in d["diff"] for d in divs)  # the recorded asks are compared too


@pytest.mark.parametrize("suite,parent,knob,other,limit", [
    ("navila-lh", "initial_nav.py", "confirm_stop: int = 2", "confirm_stop: int = 1", 6),
    ("arena-lh-l1", "initial_arm.py", "max_retries: int = 3", "max_retries: int = 1", 4)])
def test_a_child_scored_after_its_parent_replays_its_recorded_rows(tmp_path, monkeypatch, suite, parent, knob, other,
                                                                   limit):
    import msgpack

    from adahvla_jax.replay import load
    first, changed = _shown_frames_checked(monkeypatch)
    parent = REVISIONS / parent
    cfg = EvalConfig(env=EnvConfig(suite=suite), split="adapt", limit=limit,
                     rollout=RolloutConfig(repeats=1, local_processes=1, record_rows=True))
    build_run(cfg).score({"parent": parent}, {"parent": tmp_path / "parent"}, show_progress=False)
    files = sorted((tmp_path / "parent" / "rows").glob("*.rows"))
    assert len(files) == limit
    # one record of another draw under this draw's name: refused (the first row is not the child's), stepped in full
    wrong = load(files[1])
    wrong.update({k: load(files[0])[k] for k in ("instance", "key")})
    files[0].write_bytes(msgpack.packb(wrong, use_bin_type=True))
    refused = load(files[0])["instance"]
    src, ret = parent.read_text(), '    return Handoff(query="" if stop else s.query, state=s, stop=stop, refresh=refresh,'
    assert src.count(ret) == 1
    kids = {**_children(src, knob, other),  # refreshes the VLA's buffer at R_3: it runs on from the restored row
            "refresh": src.replace(ret, "    refresh = refresh or obs.request_id == 3\n" + ret)}
    runs = _on_and_off(tmp_path, suite, parent, kids, limit, records=tmp_path / "parent")
    per = {k: [o for o in runs[True][1][k]["per_instance"] if o["instance_id"] != refused] for k in kids}
    assert all(o["followed"] == 0 for k in kids for o in runs[True][1][k]["per_instance"] if o["instance_id"] == refused)
    assert all(o["decisions"] - 1 <= o["followed"] for o in per["same"])  # replayed: stepped at most once, to stop
    assert any(o["divergence"] for o in per["knob"])
    assert sum(o["followed"] == 3 and o["decisions"] > 5 for o in per["refresh"]) >= 2  # (where the parent did not refresh there)
    assert all(o["followed"] == 5 and "R_5" in o["reason"] for o in per["breaks"])
    assert first and not changed, changed[:3]


def _shown_frames_checked(monkeypatch):
    """Every frame a reasoner is shown stays the frame of its boundary (a record written into
    arrays that earlier views hold would change them): (first hashes, changed (key, R)) filled
    in as the asks come."""
    from adahvla_jax.reasoner_service import Reasoners
    first, changed, ask = {}, [], Reasoners.__call__

    def checked(self, key, kind, payload):
        for r in payload.get("frames", []):
            v = self.frames[self.index[key]].get(r)
            if v is not None:
                h = hash(np.asarray(v.segmentation).tobytes() + np.asarray(v.depth).tobytes())
                if first.setdefault((id(self), key, r), h) != h:
                    changed.append((key, r))
        return ask(self, key, kind, payload)
    monkeypatch.setattr(Reasoners, "__call__", checked)
    return first, changed


def test_where_every_row_replays_the_frames_already_shown_stay_as_they_were(tmp_path, monkeypatch):
    """A batch of replaying rows only runs no segment; the records it writes must not land in the
    arrays the last boundary's views (and so the reasoner's history frames) still hold."""
    parent = REVISIONS / "initial_arm.py"
    cfg = EvalConfig(env=EnvConfig(suite="arena-lh-l1"), split="adapt", limit=3,
                     rollout=RolloutConfig(repeats=1, local_processes=1, record_rows=True))
    build_run(cfg).score({"parent": parent}, {"parent": tmp_path / "parent"}, show_progress=False)
    first, changed = _shown_frames_checked(monkeypatch)
    cfg = EvalConfig(env=EnvConfig(suite="arena-lh-l1"), split="adapt", limit=3,
                     rollout=RolloutConfig(repeats=1, local_processes=1))
    res = build_run(cfg).score({"same": parent}, {"same": tmp_path / "same"}, show_progress=False,
                               shadows={"same": parent}, shadow_records={"same": tmp_path / "parent"})
    assert all(o["decisions"] - 1 <= o["followed"] for o in res["same"]["per_instance"])  # all replayed
    assert len(first) > 3 and not changed, changed[:3]
