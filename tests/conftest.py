"""Test set-up. The Menagerie models come from the copy shipped in the package
(envs_mjx/menagerie.py), as for a user; an explicit MENAGERIE_ROOT still overrides it."""

import os

import pytest

# The suite compiles with XLA's backend (LLVM) optimisation off: compiling is most of what an MJX
# test costs on a CPU (the Panda's MJX segment 98 -> 61 s, its render parity 51 -> 26 s), and the
# pinned outcomes (tests/golden) come out the same at both levels. Set before JAX starts, so every
# worker and every CLI a test runs in a subprocess inherits it.
if "--xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()

# MJX on a CPU needs an XLA flag before JAX starts (deep kinematic chains; see docs/architecture.md).
from envs_mjx.jax_setup import CACHE_ENV, prepare_jax  # noqa: E402

prepare_jax()
# The suite measures what a cold CI machine compiles: the CLIs it runs (here or in subprocesses,
# which inherit this) keep no persistent compilation cache.
os.environ[CACHE_ENV] = ""

# The fake world (tests/fake_world.py): engine, sandbox and adapt tests without Menagerie scenes.
from adahvla_jax.worlds import register_world  # noqa: E402

register_world("tests.fake_world:WORLD")


@pytest.fixture(autouse=True)
def _no_persistent_compilation_cache():
    """A test that turned JAX's persistent cache on would warm every later test's compiles."""
    yield
    import jax
    assert not jax.config.jax_compilation_cache_dir, "a test left JAX's persistent compilation cache on"
