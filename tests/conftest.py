"""Test set-up: models from ../shared/menagerie when it exists (machines without internet)."""

import os
from pathlib import Path

_SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "menagerie"
if "MENAGERIE_ROOT" not in os.environ and _SHARED.is_dir():
    os.environ["MENAGERIE_ROOT"] = str(_SHARED)
# MJX on a CPU needs an XLA flag before JAX starts (deep kinematic chains; see docs/architecture.md).
from envs_mjx.jax_setup import prepare_jax  # noqa: E402

prepare_jax()

# The fake world (tests/fake_world.py): engine, sandbox and adapt tests without Menagerie scenes.
from adahvla_jax.worlds import register_world  # noqa: E402

register_world("tests.fake_world:WORLD")
