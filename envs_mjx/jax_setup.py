"""Process-level JAX set-up: XLA flags that must be set before JAX starts (CLI entry points call
``prepare_jax``), a CPU lowering fix that MJX physics (``MjxPhysics``, the Go2 joystick env)
applies when it is built, and the matmul precision MJX physics is traced with."""

from __future__ import annotations

import contextlib
import importlib.abc
import io
import math
import os
import re
import sys
from importlib import metadata

# jaxlib's CPU LAPACK kernels split a batch over XLA's intra-op threads once
# batch x (a kernel's cost per matrix) reaches this many (read from jaxlib 0.10's lapack_kernels).
LAPACK_FANOUT_COST = 200_000


def _old_jaxlib() -> bool:
    """jaxlib < 0.11, the version this CPU host and CI install (the GPU machines have newer)."""
    try:
        return tuple(int(x) for x in metadata.version("jaxlib").split(".")[:2]) < (0, 11)
    except (metadata.PackageNotFoundError, ValueError):
        return False


def prepare_jax() -> None:
    """MJX on a CPU needs --xla_cpu_use_fusion_emitters=false for deep kinematic chains (the
    Panda's 9 links: ~30 steps/s without it, 14k with it). The XLA of jaxlib >= 0.11 (the GPU
    machines) rejects the flag as unknown, so it is set only for older jaxlibs."""
    flags = os.environ.get("XLA_FLAGS", "")
    if _old_jaxlib() and "--xla_cpu_use_fusion_emitters" not in flags:
        os.environ["XLA_FLAGS"] = (flags + " --xla_cpu_use_fusion_emitters=false").strip()
    quiet_mjx_warp()


# mujoco-mjx 3.17 prints these two lines (with print, on stdout) at every import of mujoco.mjx
# when the optional `warp` package is absent, which is the normal case here (the JAX impl is used).
# Only that exact reason is dropped: a warp that is installed but fails to load still says so.
_KNOWN_HARMLESS = re.compile(r"^Failed to import (mujoco_)?warp: No module named 'warp'\n?$")
_WARP_MODULE = "mujoco.mjx.warp"


class _QuietLoader(importlib.abc.Loader):
    def __init__(self, inner):
        self.inner = inner

    def create_module(self, spec):
        return self.inner.create_module(spec)

    def exec_module(self, module):
        buf = io.StringIO()
        try:
            with contextlib.redirect_stdout(buf):
                self.inner.exec_module(module)
        finally:
            sys.stdout.write("".join(l for l in buf.getvalue().splitlines(keepends=True)
                                     if not _KNOWN_HARMLESS.match(l)))


class _QuietMjxWarp(importlib.abc.MetaPathFinder):
    """Finds mujoco.mjx.warp with the other finders and runs it with the known message filtered."""

    def find_spec(self, name, path, target=None):
        if name != _WARP_MODULE:
            return None
        for finder in sys.meta_path:
            if finder is self or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(name, path, target)
            if spec is not None and spec.loader is not None:
                spec.loader = _QuietLoader(spec.loader)
                return spec
        return None


def quiet_mjx_warp() -> None:
    """Drop MJX's "Failed to import mujoco_warp: No module named 'warp'" from every later import
    of mujoco.mjx in this process (prepare_jax calls it)."""
    if not any(isinstance(f, _QuietMjxWarp) for f in sys.meta_path):
        sys.meta_path.insert(0, _QuietMjxWarp())


def compilation_cache(path: str | os.PathLike | None) -> None:
    """JAX's persistent compilation cache in ``path`` (None or "" leaves it off): a second run of
    the same programs (another evaluate or adapt of the same world, batch and executor) loads its
    compiled segments instead of compiling them again. Programs that compile in under 0.5 s are not
    worth a file."""
    if not path:
        return
    import jax
    os.makedirs(path, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


# Overrides the CLIs' default cache folder; "" turns the cache off (the test suite does, so that
# it measures what a cold CI machine compiles).
CACHE_ENV = "ADAHVLA_JAX_CACHE"


def default_cache_dir() -> str:
    """The CLIs' default compilation cache: $ADAHVLA_JAX_CACHE when set ("" for none), else
    ~/.cache/adahvla-jax/xla (XDG_CACHE_HOME honoured)."""
    if CACHE_ENV in os.environ:
        return os.environ[CACHE_ENV]
    root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(root, "adahvla-jax", "xla")


def add_cache_option(ap) -> None:
    """``--jax-cache DIR`` on an argparse parser, for every CLI that compiles (pass its value to
    ``compilation_cache``)."""
    ap.add_argument("--jax-cache", default=default_cache_dir(), metavar="DIR",
                    help="JAX's persistent compilation cache: a repeated run loads its compiled programs "
                         f"instead of compiling them again (default %(default)r, from ${CACHE_ENV} when set; "
                         "'' turns it off)")


# Matrix products in MJX physics. On an Ampere or Hopper GPU, JAX's default float32 dot rounds
# its inputs to TF32 (10 mantissa bits); MJX's contact solver is not accurate enough with that.
# A share of Go2 states then blow up in the first control step (6 % of 256 with random actions
# under a TF32 emulation on the CPU, none in float32), the blow-ups that kept PPO on an H100
# from learning; in full float32 it learned on an H200 in 295 s. CPUs compute float32 dots in
# full whatever this says.
PHYSICS_MATMUL_PRECISION = "highest"


def physics_precision():
    """Context to trace MJX physics in: its dots in full float32 on every platform. Only what is
    traced inside it is affected (policy networks keep the platform's default)."""
    import jax
    return jax.default_matmul_precision(PHYSICS_MATMUL_PRECISION)


_inlined = False


def inline_lapack() -> None:
    """Keep jaxlib < 0.11's CPU Cholesky and triangular solves from deadlocking.

    Over a large enough batch, those LAPACK kernels hand slices of it to XLA's intra-op thread
    pool and block that pool thread until the slices are done. A program that runs as many such
    calls at once as the pool has threads waits for ever: MJX's step has independent batched
    Cholesky factorisations (the mass matrix, the implicit integrator's, the Newton solver's),
    and on a 2-core host the Panda scene hung from 7 instances up (46 dofs: 32k per matrix).
    jaxlib 0.11 runs those slices inline. Here each call is lowered as a sequence of calls on
    batch slices below the hand-off size, which run inline and cannot wait on the pool."""
    global _inlined
    if _inlined or not _old_jaxlib():
        return
    from jax._src.interpreters import mlir
    from jax._src.lax import linalg

    cost = {  # per matrix, as the kernels estimate it (at least)
        linalg.cholesky_p: lambda a: a.shape[-1] ** 3 // 3,
        linalg.triangular_solve_p: lambda a, b: b.shape[-2] * b.shape[-1] * max(b.shape[-2:]),
    }
    cpu = mlir._platform_specific_lowerings["cpu"]
    for prim, per_matrix in cost.items():
        if prim in cpu:
            mlir.register_lowering(prim, _sliced(prim, cpu[prim].rule, per_matrix), platform="cpu")
    _inlined = True


def _sliced(prim, rule, per_matrix):
    from jax._src.interpreters import mlir

    def lower(ctx, *operands, **params):
        avals = ctx.avals_in
        batch = avals[0].shape[:-2]
        n = math.prod(batch)
        chunk = max(1, (LAPACK_FANOUT_COST - 1) // max(1, per_matrix(*avals)))
        if n <= chunk:
            return rule(ctx, *operands, **params)

        def sliced(*xs):
            import jax.numpy as jnp
            flat = [x.reshape((n, *x.shape[len(batch):])) for x in xs]
            parts = [prim.bind(*(f[i:i + chunk] for f in flat), **params) for i in range(0, n, chunk)]
            out = jnp.concatenate(parts)
            return out.reshape((*batch, *out.shape[1:]))
        return mlir.lower_fun(sliced, multiple_results=False)(ctx, *operands)
    return lower
