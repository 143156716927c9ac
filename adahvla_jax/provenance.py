"""Where a result came from: the commit, the machine, the date and the robot models' copy, recorded in every results.json
so that a table built from it can say so (adapt.results_page)."""

from __future__ import annotations

import platform
import subprocess
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _git(*args: str) -> str:
    try:
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def machine() -> str:
    """The CPU's model name and core count (what every CPU timing depends on)."""
    import os
    name = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                name = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{name}, {os.cpu_count()} cores"


def provenance() -> dict:
    import jax
    commit = _git("rev-parse", "--short=12", "HEAD")
    dirty = bool(_git("status", "--porcelain", "--untracked-files=no"))
    from envs_mjx.menagerie import models_used
    return {"commit": commit or "unknown", "dirty": dirty, "machine": machine(),
            "device": jax.devices()[0].device_kind, "date": time.strftime("%Y-%m-%d", time.gmtime()),
            "menagerie": models_used()}  # which copy of the robot models the run loaded
