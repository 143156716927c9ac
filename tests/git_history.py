"""A JSON file as an earlier commit had it (for the data-file version tests)."""

import json
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def json_at(commit: str, path: str) -> dict:
    """``path`` (relative to the repository) at ``commit``; the test is skipped where the git
    history is not available (an installed copy, a shallow clone without that commit)."""
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "show", f"{commit}:{path}"], capture_output=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("git history is not available here")
    return json.loads(out.stdout)
