import sys

import pytest

from adahvla_jax.cli import build_parser, config_from_args
from adahvla_jax.config import EnvConfig, EvalConfig, HarnessConfig
from adahvla_jax.evaluate import build_run, make_reasoner


def test_perceiving_is_registered_with_its_skill():
    args = build_parser().parse_args(["--reasoner", "perceiving", "--reasoner-skill", "0.5", "--seed", "3"])
    cfg = config_from_args(args)
    nav = make_reasoner(cfg)
    arm = make_reasoner(EvalConfig(env=EnvConfig(suite="arena-lh-l1"), harness=cfg.harness, rollout=cfg.rollout))
    assert type(nav).__name__ == "PerceivingReasoner" and type(arm).__name__ == "PerceivingArmReasoner"
    assert (nav.skill, nav.seed, nav.privileged) == (0.5, 3, False) and (arm.skill, arm.privileged) == (0.5, False)
    with pytest.raises(ValueError, match="reasoner-skill"):
        make_reasoner(EvalConfig(harness=HarnessConfig(reasoner="perceiving", reasoner_skill=2.0)))


@pytest.mark.parametrize("suite", ["navila-lh", "arena-lh-l1", "arena-lh-l2"])
def test_the_default_reasoner_is_the_perceiving_one(suite):
    cfg = config_from_args(build_parser().parse_args(["--suite", suite]))
    backend = make_reasoner(cfg)
    assert type(backend).__name__.startswith("Perceiving") and not backend.privileged
    assert make_reasoner(EvalConfig(env=EnvConfig(suite=suite))).name == backend.name  # the library's too


def test_oracle_by_name_and_grounded_as_a_deprecated_alias_with_one_warning(monkeypatch, capsys):
    monkeypatch.setattr(sys.modules["adahvla_jax.evaluate"], "_warned", set())
    oracle = make_reasoner(EvalConfig(harness=HarnessConfig(reasoner="oracle", reasoner_error=0.1)))
    assert (type(oracle).__name__, oracle.privileged, oracle.error_rate) == ("OracleReasoner", True, 0.1)
    assert capsys.readouterr().err == ""
    for _ in range(2):
        old = make_reasoner(EvalConfig(env=EnvConfig(suite="arena-lh-l1"), harness=HarnessConfig(reasoner="grounded")))
        assert type(old).__name__ == "OracleArmReasoner"
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "deprecated" in err[0] and "oracle" in err[0]
    run = build_run(EvalConfig(harness=HarnessConfig(reasoner="grounded")))
    assert run.config.harness.reasoner == "oracle"  # results.json records the new name


def test_help_says_reasoner_error_is_the_oracles_only():
    text = " ".join(build_parser().format_help().split())
    assert "oracle only" in text and "perceiving only" in text and "the default" in text
