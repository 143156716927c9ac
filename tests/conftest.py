"""Test set-up: models from ../shared/menagerie when it exists (machines without internet)."""

import os
from pathlib import Path

_SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "menagerie"
if "MENAGERIE_ROOT" not in os.environ and _SHARED.is_dir():
    os.environ["MENAGERIE_ROOT"] = str(_SHARED)
# MJX on a CPU needs this before JAX starts (deep kinematic chains; see docs/architecture.md).
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=false")
