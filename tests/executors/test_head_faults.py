"""A plugged head that goes wrong says so: wrong output shapes fail at trace time naming the head,
a non-finite output fails only its own instance with its own reason, load errors are one line, two
checkpoints of one head in one process each run on their own weights, the camera reaches the head."""

import json

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from adahvla_jax import cli
from adahvla_jax.config import EnvConfig, EvalConfig, ExecutorConfig, HarnessConfig, RolloutConfig
from adahvla_jax.engine import Item, run_batch
from adahvla_jax.evaluate import build_run
from adahvla_jax.worlds import get_world, load_suite, programs
from adahvla_jax.worlds.executor_io import checked_act
from adahvla_jax.worlds.navigation.segment import ACTION as NAV_ACTION
from adahvla_jax.worlds.tabletop.segment import ACTION as ARM_ACTION
from examples.tiny_head import init_params
from executors.base import Frames
from executors.flax_arm_head import FlaxArmHead
from executors.flax_head import FlaxHead, input_size, save_params
from executors.navila_procedural import NavilaConfig
from executors.skills import N_FEATURES
from harness.reasoners.oracle import OracleReasoner
from harness.sandbox import revision_digest
from tests.executors.faulty_heads import Head, params

CAMERA = (16, 12)
ENV = EnvConfig(suite="navila-lh", backend="mujoco", body="base", width=CAMERA[0], height=CAMERA[1])
SMALL = NavilaConfig(width=CAMERA[0], height=CAMERA[1], noise=0.0)


def rollout(executor, instances, max_decisions=2):
    suite = load_suite("navila-lh")
    path = get_world("navigation").harnesses["single-vla"]
    d = revision_digest(path.read_text())
    items = [Item(f"k{i}", d, inst, 0) for i, inst in enumerate(instances)]
    return run_batch(items, suite, ENV, executor, {d: str(path)}, OracleReasoner(),
                     RolloutConfig(max_decisions=max_decisions))


@pytest.mark.parametrize("out", [(7,), (20,), (2, 10)])
def test_wrong_output_shape_fails_at_trace_time_naming_the_head(out):
    head = FlaxHead(Head(out), params(Head(out)), name="bad-head", config=SMALL)
    inst = load_suite("navila-lh")["instances"][0]
    with pytest.raises(ValueError, match=rf"head 'bad-head' returned \({', '.join(map(str, out))},?\) float32 .*"
                                         r"expected \(10,\) float: one logit per executors.base.ACTIONS"):
        rollout(head, [inst])


def test_non_finite_output_fails_its_own_instance_only():
    module = Head()
    weights = params(module)
    clean = FlaxHead(module, weights, name="nan-head", config=SMALL)
    instances = load_suite("navila-lh")["instances"]
    first_verb = [int(clean.encode(i["instruction"])["verb"][0]) for i in instances]
    a = 0
    b = next(k for k, v in enumerate(first_verb) if v != first_verb[a])
    pair = [instances[a], instances[b]]
    faulty = FlaxHead(Head(nan_verb=first_verb[a]), weights, name="nan-head", config=SMALL)
    bad, other = rollout(faulty, pair)
    assert bad.status == "failed" and bad.reason.startswith("executor: non-finite output at R_0 from 'nan-head'")
    assert "physics" not in bad.reason and bad.metrics == {}
    _, reference = rollout(clean, pair)  # the same weights, never NaN
    assert other.status != "failed" and other.decisions >= 1
    assert (other.status, other.reason, other.decisions, other.sim_seconds, other.metrics) == \
        (reference.status, reference.reason, reference.decisions, reference.sim_seconds, reference.metrics)


def cli_error(capsys, *args) -> str:
    rc = cli.main(["--suite", "navila-lh", "--split", "adapt", "--limit", "1", "--repeats", "1", "--camera", "16x12",
                   "--max-decisions", "2", "--no-progress", *args])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1, err
    return err


def test_exception_in_make_is_one_line_naming_the_head(capsys):
    err = cli_error(capsys, "--executor", "tests.executors.faulty_heads:make_raising")
    assert "tests.executors.faulty_heads:make_raising" in err and \
        "RuntimeError: the converted weights do not match this module" in err


def test_missing_checkpoint_is_one_line_naming_the_head_and_path(capsys, tmp_path):
    missing = tmp_path / "no_such_ckpt"
    err = cli_error(capsys, "--executor", "examples.tiny_head:make", "--checkpoint", str(missing))
    assert err == f"error: executor 'examples.tiny_head:make': no orbax checkpoint at {missing}"
    err = cli_error(capsys, "--executor", "tests.executors.faulty_heads:make_no_checkpoint",
                    "--checkpoint", str(missing))
    assert "takes no checkpoint" in err
    err = cli_error(capsys, "--executor", "tests.executors.faulty_heads:no_such_factory")
    assert "tests.executors.faulty_heads:no_such_factory" in err


def eval_config(checkpoint, **kw) -> EvalConfig:
    return EvalConfig(env=ENV, executor=ExecutorConfig(name="examples.tiny_head:make", checkpoint=str(checkpoint)),
                      harness=HarnessConfig(harness="single-vla"), rollout=RolloutConfig(repeats=1, max_decisions=3),
                      split="adapt", limit=2, **kw)


def score(checkpoint, out):
    run = build_run(eval_config(checkpoint))
    res = run.score({"single-vla": run.harness("single-vla")}, {"single-vla": out}, show_progress=False)["single-vla"]
    assert json.loads((out / "results.json").read_text())["executor"] == res["executor"]
    return res, [(o["status"], o["decisions"], o["sim_seconds"], o["metrics"]) for o in res["per_instance"]]


@pytest.mark.slow
def test_two_checkpoints_of_one_head_in_one_process_run_on_their_own_weights(tmp_path):
    ck_a = save_params(init_params(seed=2), tmp_path / "a")  # two heads that move on these instances
    ck_b = save_params(init_params(seed=7), tmp_path / "b")
    res_a, a = score(ck_a, tmp_path / "run_a")
    traces = programs.TRACES["count"]
    res_b, b = score(ck_b, tmp_path / "run_b")
    res_a2, a2 = score(ck_a, tmp_path / "run_a2")
    assert programs.TRACES["count"] == traces  # the second checkpoint reused the program: weights are arguments
    assert a2 == a and b != a
    assert any(m["path_length"] > 0 for *_, m in a + b)  # they moved: the comparison means something
    programs._PROGRAMS.clear()  # B alone, compiled afresh, gives what B gave after A
    assert score(ck_b, tmp_path / "run_b2")[1] == b
    # results.json says which head and weights ran
    ra, rb = res_a["executor"], res_b["executor"]
    assert ra["spec"] == rb["spec"] == "examples.tiny_head:make" and ra["name"] == "tiny-head"
    assert ra["checkpoint"] == str(ck_a) and rb["checkpoint"] == str(ck_b)
    assert len(ra["digest"]) == 64 and ra["digest"] != rb["digest"] and res_a2["executor"] == ra


def test_the_world_camera_reaches_the_head_or_the_mismatch_is_named():
    run = build_run(EvalConfig(env=ENV, executor=ExecutorConfig(name="tests.executors.faulty_heads:make_no_checkpoint"),
                               split="adapt", limit=1))
    assert (run.executor.config.width, run.executor.config.height) == CAMERA
    with pytest.raises(ValueError, match=r"'tests.executors.faulty_heads:make_fixed_camera' was built for a 40x30 "
                                         r"camera, but the world's camera is 16x12"):
        build_run(EvalConfig(env=ENV, executor=ExecutorConfig(name="tests.executors.faulty_heads:make_fixed_camera"),
                             split="adapt", limit=1))


def test_the_shipped_table_top_head_by_module_attr_gets_the_camera_and_a_navigation_head_is_refused(tmp_path):
    env = EnvConfig(suite="arena-lh-l1", backend="mujoco", width=CAMERA[0], height=CAMERA[1])
    run = build_run(EvalConfig(env=env, executor=ExecutorConfig(name="executors.vla.head:load"), split="adapt",
                               limit=1))
    assert (run.executor.config.width, run.executor.config.height, run.executor.config.level) == (*CAMERA, "high")
    ckpt = save_params(init_params(seed=1), tmp_path / "ckpt")
    with pytest.raises(ValueError, match=r"executor 'examples.tiny_head:make': its factory .* raised TypeError: head "
                                         r"'tiny-head': a navigation head takes a NavilaConfig, got ArenaConfig"):
        build_run(EvalConfig(env=env, executor=ExecutorConfig(name="examples.tiny_head:make", checkpoint=str(ckpt)),
                             split="adapt", limit=1))
    with pytest.raises(ValueError, match=r"executor 'tests.executors.faulty_heads:make_fixed_camera' is a navigation "
                                         r"executor; suite arena-lh-l1 is of the tabletop world"):
        build_run(EvalConfig(env=env, executor=ExecutorConfig(name="tests.executors.faulty_heads:make_fixed_camera"),
                             split="adapt", limit=1))


class _Arm(nn.Module):
    out: int = 7

    @nn.compact
    def __call__(self, x):
        return nn.Dense(self.out)(x)


def test_table_top_head_output_is_checked_at_trace_time_and_per_instance():
    feats = jnp.zeros((3, N_FEATURES))
    good = FlaxArmHead(_Arm(), _Arm().init(jax.random.PRNGKey(0), feats[0]), name="arm-head")
    assert good.motor(feats, None).shape == (3, 7) and good.world == "tabletop"
    bad = FlaxArmHead(_Arm(6), _Arm(6).init(jax.random.PRNGKey(0), feats[0]), name="arm-head")
    with pytest.raises(ValueError, match=r"head 'arm-head' returned \(3, 6\) float32 .* expected \(3, 7\) float"):
        jax.jit(bad.motor)(feats, None)

    class Emits:  # whatever act returns, the segment's check sees it: NaN in instance 1 only
        name, params = "emits", None

        def act(self, es, frames, query, ctx, t):
            return es, jnp.ones((3, 7)).at[1, 4].set(jnp.nan)
    frames = Frames(jnp.zeros((3, 4, 4), jnp.int16), jnp.zeros((3, 4, 4)))
    _, action, fault = jax.jit(lambda f: checked_act(Emits(), None, ARM_ACTION, None, f, {}, None, 0))(frames)
    assert fault.tolist() == [False, True, False] and np.asarray(action)[1].tolist() == [0.0] * 7
    assert np.isfinite(np.asarray(action)).all()
    with pytest.raises(ValueError, match=r"executor 'emits' returned actions \(3, 7\) float32; expected \(3,\) int"):
        checked_act(Emits(), None, NAV_ACTION, None, frames, {}, None, 0)


def test_an_exception_inside_apply_is_one_line_at_load(capsys):
    err = cli_error(capsys, "--executor", "tests.executors.faulty_heads:make_apply_raises")
    assert err.startswith("error: executor 'tests.executors.faulty_heads:make_apply_raises': head 'raising-head': "
                          f"its module fails on input ({input_size(NavilaConfig().buffer)},)")
    assert "TypeError: dot_general requires contracting dimensions" in err


def test_a_checkpoint_tree_that_does_not_fit_the_module_is_one_line_at_load(capsys):
    err = cli_error(capsys, "--executor", "tests.executors.faulty_heads:make_wrong_tree")
    assert "head 'wrong-tree-head': the checkpoint's tree does not fit Two: missing ['params']['hidden']" in err
    assert "unexpected ['params']['Dense_0']" in err and "ScopeParamNotFoundError" not in err
    err = cli_error(capsys, "--executor", "tests.executors.faulty_heads:make_wrong_shapes")
    assert "head 'wrong-shape-head': the checkpoint's tree does not fit Head: ['params']['Dense_0']['kernel'] is " \
           f"({input_size(4)}, 10), the module wants ({input_size(NavilaConfig().buffer)}, 10)" in err


def test_a_good_head_passes_the_load_check_and_a_bad_arm_head_does_not():
    FlaxHead(Head(), params(Head()), name="ok", config=NavilaConfig()).check_load()
    feats = jnp.zeros(N_FEATURES)
    FlaxArmHead(_Arm(), _Arm().init(jax.random.PRNGKey(0), feats), name="arm").check_load()
    with pytest.raises(ValueError, match=r"head 'arm' returned \(6,\) float32 for input \(\d+,\); expected \(7,\)"):
        FlaxArmHead(_Arm(6), _Arm(6).init(jax.random.PRNGKey(0), feats), name="arm").check_load()
