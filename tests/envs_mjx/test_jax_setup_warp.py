"""MJX's known-harmless "Failed to import mujoco_warp" is not shown once JAX is set up."""

import importlib.util
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(importlib.util.find_spec("warp") is not None,
                                reason="warp is installed: MJX prints nothing to suppress")


def _run(code):
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return r.stdout


def test_mjx_prints_it_without_the_set_up():  # the control: the message is real
    assert "Failed to import mujoco_warp" in _run("from mujoco import mjx")


def test_prepare_jax_drops_only_that_message():
    out = _run("from envs_mjx.jax_setup import prepare_jax; prepare_jax()\n"
               "from mujoco import mjx; import mujoco.mjx.warp as w\n"
               "print('mjx', hasattr(mjx, 'step'), w.WARP_INSTALLED)")
    assert out == "mjx True False\n"
