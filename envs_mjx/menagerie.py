"""Where the MuJoCo Menagerie robot models come from: the mujoco-menagerie package, never a copy in
this project (MENAGERIE_ROOT points it at a local folder on machines without internet access)."""

from __future__ import annotations

from pathlib import Path


def menagerie_dir(robot: str) -> Path:
    """The Menagerie model folder of ``robot`` ("unitree_go2", "franka_emika_panda")."""
    try:
        import mujoco_menagerie as mm
        return Path(mm.get(robot).path())
    except Exception as e:  # noqa: BLE001 - turn any resolver failure into an actionable message
        raise FileNotFoundError(
            f"could not find the Menagerie model {robot!r} ({e}). On a machine without internet "
            f"access set MENAGERIE_ROOT to a folder holding {robot}/ (for this repo's tests: "
            f"MENAGERIE_ROOT=../shared/menagerie)") from e
