"""``--out`` as the CLIs take it: checked before anything runs, so a bad folder ends in one line."""

from __future__ import annotations

from pathlib import Path


def check_out_dir(path) -> Path:
    """``path`` as a Path if it is, or can become, a folder; else ValueError naming it (one line).

    Refused: an empty string (it would silently mean the current folder), an existing file, and a
    folder below an existing file (mkdir would end in a NotADirectoryError traceback). Nothing is
    created here.
    """
    if path is None or not str(path).strip():
        raise ValueError(f"--out {str(path)!r} is empty; name a folder")
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"--out {str(p)!r} is a file, not a folder")
    for parent in p.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(f"--out {str(p)!r} is under {str(parent)!r}, which is a file")
            break
    return p
