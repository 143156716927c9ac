"""JAX set-up for MJX physics: the CPU LAPACK fix (concurrent batched Cholesky solves finish and
stay exact) and the full-float32 matmul precision the physics is traced with."""

import pytest
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]

# Eight independent batched factor-and-solve pairs per call (an MJX step has three: mass matrix,
# implicit integrator, Newton solver) at the Panda scene's 46 dofs. Without the fix this hung on
# the 2-core host in some runs (1 of 3 with another job on the CPU, 2 of 3 without); the HLO test
# below is the deterministic one. Run apart so that a hang fails the test by its timeout.
PROGRAM = textwrap.dedent("""
    import numpy as np
    from envs_mjx.jax_setup import inline_lapack
    inline_lapack()
    import jax, jax.numpy as jnp
    B, n = 64, 46
    r = np.random.default_rng(0).normal(size=(8, B, n, n)).astype(np.float32)
    spd = r @ r.transpose(0, 1, 3, 2) + n * np.eye(n, dtype=np.float32)
    f = jax.jit(lambda x: jnp.stack([jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(x[i]), x[i][..., :1])
                                     for i in range(8)]))
    for k in range(200):
        out = f(jnp.asarray(spd) + k)
    out = np.asarray(out)
    a = (spd + 199).astype(np.float64)
    want = np.linalg.solve(a, a[..., :1])
    print(float(np.abs(out - want).max()))
""")


@pytest.mark.slow
def test_concurrent_batched_cholesky_finishes_on_cpu():
    r = subprocess.run([sys.executable, "-c", PROGRAM], capture_output=True, text=True, timeout=240,
                       env={"JAX_PLATFORMS": "cpu", "PATH": "", "PYTHONPATH": str(ROOT)})
    assert r.returncode == 0, r.stderr[-2000:]
    assert float(r.stdout.split()[-1]) < 1e-3  # solves of a against its own first column: e1


def test_large_batches_are_lowered_in_slices_that_run_inline():
    import jax
    import jax.numpy as jnp
    from envs_mjx.jax_setup import inline_lapack
    inline_lapack()
    x = jnp.eye(46)[None].repeat(6, 0) * 4.0  # 6 x 46^3 / 3 < the hand-off size: one call
    hlo = jax.jit(jnp.linalg.cholesky).lower(x).as_text()
    assert hlo.count("lapack_spotrf") == 1
    big = jax.jit(jnp.linalg.cholesky).lower(jnp.eye(46)[None].repeat(64, 0)).as_text()
    assert big.count("lapack_spotrf") == 11  # 64 in slices of 6
    solve = jax.jit(lambda a, b: jax.scipy.linalg.cho_solve((a, True), b))
    a, b = jnp.eye(46)[None].repeat(128, 0), jnp.ones((128, 46, 1))
    assert solve.lower(a, b).as_text().count("lapack_strsm") == 4  # two solves, each 2 x 94 (46 x 46 x 1)
    np.testing.assert_allclose(np.asarray(jnp.linalg.cholesky(x)), 2.0 * np.eye(46)[None].repeat(6, 0))


def _dot_precisions(lowered) -> list[str]:
    text = lowered.as_text()
    return [line.split("precision = [")[1].split("]")[0] if "precision = [" in line else "none"
            for line in text.splitlines() if "stablehlo.dot_general" in line]


@pytest.mark.slow
def test_mjx_physics_is_traced_with_full_float32_dots():
    """On an H100 float32 dots default to TF32, which blew up Go2 states in training; every
    dot of the physics (step, forward, camera) and of the Go2 training env (reset, step) asks for HIGHEST."""
    import jax
    import jax.numpy as jnp

    from envs_mjx.go2 import joystick as J
    from envs_mjx.go2 import suite
    from envs_mjx.go2.nav_env import BatchConfig, NavBatch
    d = suite.load()
    nav = NavBatch(BatchConfig(body="base", backend="mjx", width=4, height=3), d["instances"][:2],
                   {lay["name"]: lay for lay in d["layouts"]})
    phys = nav.physics
    data = jax.eval_shape(phys.init, phys.model, nav.qpos0)
    ctrl = jnp.zeros((nav.batch, nav.model.nu))
    env = J.Go2Joystick(J.JoystickConfig(sim_dt=0.004))
    state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    lowered = {
        "init": jax.jit(phys.init).lower(phys.model, nav.qpos0),
        "step": jax.jit(phys.step, static_argnums=3).lower(phys.model, data, ctrl, 2),
        "cast": jax.jit(phys.cast).lower(phys.model, data),
        "go2 training step": jax.jit(env.step).lower(state, jnp.zeros(env.action_size)),
        "go2 training reset": jax.jit(env.reset).lower(jax.random.PRNGKey(0)),
    }
    for name, low in lowered.items():
        prec = _dot_precisions(low)
        assert prec, name  # the physics has matrix products
        assert set(prec) == {"HIGHEST, HIGHEST"}, (name, sorted(set(prec)))
