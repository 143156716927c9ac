"""Where the MuJoCo Menagerie robot models (Unitree Go2, Franka Panda) come from.

Precedence, first that applies:

1. ``MENAGERIE_ROOT`` set: ``$MENAGERIE_ROOT/<robot>/`` (a Menagerie checkout or a folder laid out
   like one). Set explicitly, it wins; a folder without the robot is an error, not a fall-through,
   so a run never silently uses a copy its user did not mean.
2. ``ADAHVLA_MENAGERIE=package``: the ``mujoco-menagerie`` package (``pip install
   'adahvla-jax[menagerie]'``), which downloads models at run time, so only when asked for.
3. Otherwise the embedded copy: ``models/menagerie.tar.xz`` inside this package holds only the
   files the ``*_mjx.xml`` variants load, with both LICENSE files. It is unpacked once into
   ``~/.cache/adahvla-jax/menagerie/<archive digest>/`` (``XDG_CACHE_HOME`` honoured), atomically:
   a rename of a complete folder, so a concurrent or interrupted first use never leaves half a model.

``models_used()`` says which copy each robot of this process came from, for results.json.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tarfile
import tempfile
from functools import lru_cache
from pathlib import Path

ARCHIVE = Path(__file__).resolve().parent / "models" / "menagerie.tar.xz"
ROOT_ENV = "MENAGERIE_ROOT"
SOURCE_ENV = "ADAHVLA_MENAGERIE"  # "package" or "embedded" (the default)

# The entry files the worlds load (envs_mjx/go2/world.py, go2/joystick.py, panda/world.py); the
# archive holds these, what they include and the meshes they name, and nothing else.
ENTRY_FILES = {"unitree_go2": ("go2_mjx.xml",), "franka_emika_panda": ("mjx_scene.xml",)}

_used: dict[str, dict] = {}


def menagerie_dir(robot: str) -> Path:
    """The Menagerie model folder of ``robot`` ("unitree_go2", "franka_emika_panda")."""
    if robot not in ENTRY_FILES:
        raise ValueError(f"unknown Menagerie robot {robot!r}; known: {', '.join(ENTRY_FILES)}")
    source, path = _resolve(robot)
    if robot not in _used or _used[robot]["path"] != str(path):
        _used[robot] = {"source": source, "path": str(path), "digest": model_digest(robot, path)}
    return path


def models_used() -> dict[str, dict]:
    """``{robot: {"source": "embedded"|"MENAGERIE_ROOT"|"package", "path": ..., "digest": ...}}``
    for every robot this process has resolved. ``digest`` hashes the files the worlds load (the
    same files give the same digest whichever copy they came from)."""
    return {k: dict(v) for k, v in _used.items()}


def provenance(robot: str) -> dict:
    """``models_used()[robot]``, resolving ``robot`` first if needed."""
    menagerie_dir(robot)
    return dict(_used[robot])


def _resolve(robot: str) -> tuple[str, Path]:
    root = os.environ.get(ROOT_ENV)
    if root:
        path = Path(root).expanduser() / robot
        if not (path / ENTRY_FILES[robot][0]).is_file():
            raise FileNotFoundError(
                f"{ROOT_ENV}={root} has no {robot}/{ENTRY_FILES[robot][0]}: point it at a folder holding "
                f"the Menagerie {robot}/ model, or unset it to use the copy shipped with adahvla-jax")
        return ROOT_ENV, path.resolve()
    source = os.environ.get(SOURCE_ENV, "embedded")
    if source == "package":
        try:
            import mujoco_menagerie as mm
            return "package", Path(mm.get(robot).path())
        except Exception as e:  # noqa: BLE001 - any resolver failure becomes one actionable line
            raise FileNotFoundError(
                f"the mujoco-menagerie package could not provide {robot!r} ({e}); unset {SOURCE_ENV} "
                f"to use the copy shipped with adahvla-jax") from e
    if source != "embedded":
        raise ValueError(f"{SOURCE_ENV}={source!r} is not one of: embedded, package")
    return "embedded", embedded_root() / robot


def archive_digest() -> str:
    return _file_digest(ARCHIVE)[:16]


@lru_cache(maxsize=None)
def _file_digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def cache_root() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "adahvla-jax" / "menagerie"


def embedded_root() -> Path:
    """The unpacked embedded copy (unpacked now if this is its first use on this machine)."""
    if not ARCHIVE.is_file():
        raise FileNotFoundError(f"the embedded Menagerie models ({ARCHIVE}) are missing from this install: "
                                f"reinstall adahvla-jax, or set {ROOT_ENV} to a Menagerie folder")
    dest = cache_root() / archive_digest()
    if dest.is_dir():
        return dest
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".unpack-", dir=dest.parent))
    except OSError as e:
        raise OSError(f"cannot unpack the embedded Menagerie models into {dest.parent} ({e}): make it "
                      f"writable, set XDG_CACHE_HOME to a writable folder, or set {ROOT_ENV}") from e
    try:
        with tarfile.open(ARCHIVE, "r:xz") as tar:
            tar.extractall(tmp, filter="data")
        os.rename(tmp, dest)  # atomic; fails if another process got there first, which is fine
    except OSError:
        if not dest.is_dir():
            raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return dest


def loaded_files(robot: str, folder: Path) -> list[str]:
    """Paths (relative to ``folder``) of the files the worlds load for ``robot``: the entry XML,
    the files it includes, the meshes/textures it names, and the LICENSE."""
    import re
    files, todo = {"LICENSE"}, list(ENTRY_FILES[robot])
    while todo:
        xml = todo.pop()
        files.add(xml)
        text = (folder / xml).read_text()
        todo += [f for f in re.findall(r'<include\s+file="([^"]+)"', text) if f not in files]
    import mujoco
    spec = mujoco.MjSpec.from_file(str(folder / ENTRY_FILES[robot][0]))
    for m in spec.meshes:
        files.add(os.path.join(spec.meshdir or "", m.file))
    for t in spec.textures:
        if t.file:
            files.add(os.path.join(spec.texturedir or "", t.file))
    for h in spec.hfields:
        if h.file:
            files.add(h.file)
    return sorted(os.path.normpath(f) for f in files)


@lru_cache(maxsize=None)
def model_digest(robot: str, folder: Path) -> str:
    """sha256 (16 hex) over the names and bytes of the files ``loaded_files`` lists."""
    h = hashlib.sha256()
    for rel in loaded_files(robot, folder):
        h.update(rel.encode() + b"\0" + (folder / rel).read_bytes() + b"\0")
    return h.hexdigest()[:16]


def build_archive(src: Path, out: Path = ARCHIVE) -> Path:
    """Pack the loaded files of both robots from a Menagerie folder ``src`` into ``out``,
    reproducibly (sorted names, fixed owner and time): ``python -m envs_mjx.menagerie SRC``."""
    import io
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp")
    with tarfile.open(tmp, "w:xz", preset=9) as tar:
        for robot in ENTRY_FILES:
            for rel in loaded_files(robot, src / robot):
                data = (src / robot / rel).read_bytes()
                info = tarfile.TarInfo(f"{robot}/{rel}")
                info.size, info.mtime, info.mode = len(data), 1704067200, 0o644
                tar.addfile(info, io.BytesIO(data))
    os.replace(tmp, out)
    return out


if __name__ == "__main__":
    import sys
    if len(sys.argv) != 2:
        sys.exit("usage: python -m envs_mjx.menagerie MENAGERIE_FOLDER   (rebuilds envs_mjx/models/menagerie.tar.xz)")
    p = build_archive(Path(sys.argv[1]))
    print(f"{p}: {p.stat().st_size / 1e6:.2f} MB, digest {archive_digest()}")
