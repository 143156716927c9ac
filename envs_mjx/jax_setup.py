"""Process-level JAX set-up that must run before JAX starts (CLI entry points call it)."""

from __future__ import annotations

import os
from importlib import metadata


def prepare_jax() -> None:
    """MJX on a CPU needs --xla_cpu_use_fusion_emitters=false for deep kinematic chains (the
    Panda's 9 links: ~30 steps/s without it, 14k with it). The XLA of jaxlib >= 0.11 (the GPU
    machines) rejects the flag as unknown, so it is set only for older jaxlibs."""
    try:
        old = tuple(int(x) for x in metadata.version("jaxlib").split(".")[:2]) < (0, 11)
    except (metadata.PackageNotFoundError, ValueError):
        old = False
    flags = os.environ.get("XLA_FLAGS", "")
    if old and "--xla_cpu_use_fusion_emitters" not in flags:
        os.environ["XLA_FLAGS"] = (flags + " --xla_cpu_use_fusion_emitters=false").strip()
