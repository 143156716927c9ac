import pytest

from adahvla_jax.evaluate import HarnessConfig, build_parser, make_reasoner


def test_perceiving_is_registered_with_its_skill():
    args = build_parser().parse_args(["--reasoner", "perceiving", "--reasoner-skill", "0.5"])
    cfg = HarnessConfig(reasoner=args.reasoner, reasoner_skill=args.reasoner_skill)
    nav, arm = make_reasoner(cfg, 3, None, "navila-lh"), make_reasoner(cfg, 3, None, "arena-lh-l1")
    assert type(nav).__name__ == "PerceivingReasoner" and type(arm).__name__ == "PerceivingArmReasoner"
    assert (nav.skill, nav.seed, nav.privileged) == (0.5, 3, False) and (arm.skill, arm.privileged) == (0.5, False)
    assert build_parser().parse_args([]).reasoner == "grounded"  # the default is unchanged
    with pytest.raises(ValueError, match="reasoner-skill"):
        make_reasoner(HarnessConfig(reasoner="perceiving", reasoner_skill=2.0), 0, None, "navila-lh")
