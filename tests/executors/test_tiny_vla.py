"""The learned tiny VLA head: shipped checkpoint through the registry, imitation quality, and the
training entry point end to end (tiny)."""

import pytest
import json

import jax
import jax.numpy as jnp
import numpy as np

from adahvla_jax import registry
from envs_mjx.panda import suite
from executors.vla import head, train


def test_shipped_checkpoint_loads_through_the_registry():
    ex = registry.make_executor("arena-tiny-vla")
    assert ex.name.startswith("arena-tiny-vla@") and ex.meta["digest"] == head.checkpoint_digest(head.SHIPPED / "checkpoint")
    meta = json.loads((head.SHIPPED / "meta.json").read_text())
    assert meta["demonstrations"]["pairs"] > 10_000 and meta["training"]["final"]["val"] < 0.01


@pytest.mark.slow
def test_head_imitates_the_scripted_actions_on_new_demonstrations():
    insts = suite.generate("arena-lh-l1", seed=777)["instances"][:2]  # neither suite's nor training's
    x, y, _, _ = train.collect(insts, 120, show_bar=False)
    ex = registry.make_executor("arena-tiny-vla")
    pred = np.asarray(ex.motor(jnp.asarray(x), None))
    pos_err = np.abs(pred[:, :3] - y[:, :3]).mean()
    assert pos_err < 0.003, pos_err  # m per step (the scripted steps are up to 0.0175)
    assert (np.sign(pred[:, 6]) == np.sign(y[:, 6])).mean() > 0.95  # open / close


@pytest.mark.slow
def test_training_entry_point_writes_a_loadable_checkpoint(tmp_path, monkeypatch):
    monkeypatch.setattr(train, "DEMO_SEEDS", {"arena-lh-l1": 12027})
    rounds = []  # what each collection returned, the DAgger round's included (not collected again)
    collect = train.collect

    def recording(*a, **k):
        got = collect(*a, **k)
        rounds.append((k.get("learner"), got))
        return got
    monkeypatch.setattr(train, "collect", recording)
    out = tmp_path / "run"
    assert train.main(["--out", str(out), "--instances", "1", "--demo-steps", "40", "--steps", "20",
                       "--hidden", "16", "--dagger", "1", "--no-progress"]) == 0
    ex = head.load(out)
    meta = json.loads((out / "meta.json").read_text())
    assert meta["hidden"] == [16] and meta["demonstrations"]["instances"] == 1
    assert [r["round"] for r in meta["dagger_rounds"]] == [0, 1] and meta["dagger_rounds"][1]["pairs"] > 0
    # a DAgger round: the head drives, the scripted skills label; the labels are not the head's own
    assert [learner is None for learner, _ in rounds] == [True, False] and rounds[1][0][1] == (16,)
    x, y, _, _ = rounds[1][1]
    assert len(x) > 0 and not np.allclose(np.asarray(ex.motor(jnp.asarray(x), None)), y, atol=1e-3)
    feats = jnp.zeros((3, meta["features"]))
    assert ex.motor(feats, None).shape == (3, 7)
    assert (out / "curve.png").exists()
    jax.clear_caches()
