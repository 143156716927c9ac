import pytest

from adahvla_jax.cli import build_parser, config_from_args
from adahvla_jax.config import EnvConfig, EvalConfig, HarnessConfig
from adahvla_jax.evaluate import make_reasoner


def test_perceiving_is_registered_with_its_skill():
    args = build_parser().parse_args(["--reasoner", "perceiving", "--reasoner-skill", "0.5", "--seed", "3"])
    cfg = config_from_args(args)
    nav = make_reasoner(cfg)
    arm = make_reasoner(EvalConfig(env=EnvConfig(suite="arena-lh-l1"), harness=cfg.harness, rollout=cfg.rollout))
    assert type(nav).__name__ == "PerceivingReasoner" and type(arm).__name__ == "PerceivingArmReasoner"
    assert (nav.skill, nav.seed, nav.privileged) == (0.5, 3, False) and (arm.skill, arm.privileged) == (0.5, False)
    assert build_parser().parse_args([]).reasoner == "grounded"  # the default is unchanged
    with pytest.raises(ValueError, match="reasoner-skill"):
        make_reasoner(EvalConfig(harness=HarnessConfig(reasoner="perceiving", reasoner_skill=2.0)))
