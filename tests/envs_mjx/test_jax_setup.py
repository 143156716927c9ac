"""The CPU LAPACK fix: concurrent batched Cholesky solves finish and stay exact."""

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
