"""The Menagerie resolver: the embedded copy by default, MENAGERIE_ROOT over it, the package only
when asked, and a record of which copy was used."""

import tarfile
from pathlib import Path

import mujoco
import pytest

from envs_mjx import menagerie as M

SHARED = Path(__file__).resolve().parents[3] / "shared" / "menagerie"


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.delenv(M.ROOT_ENV, raising=False)
    monkeypatch.delenv(M.SOURCE_ENV, raising=False)
    return tmp_path / "cache"


def test_the_archive_is_small_and_holds_both_licenses():
    assert M.ARCHIVE.stat().st_size < 6e6
    names = tarfile.open(M.ARCHIVE, "r:xz").getnames()
    assert {"unitree_go2/LICENSE", "franka_emika_panda/LICENSE", "unitree_go2/go2_mjx.xml",
            "franka_emika_panda/mjx_scene.xml", "franka_emika_panda/mjx_panda.xml"} <= set(names)
    assert not any(n.endswith((".png", "scene.xml")) and "mjx" not in n for n in names), names


def test_embedded_copy_unpacks_once_and_compiles_both_robots(fresh_cache):
    d = M.menagerie_dir("unitree_go2")
    assert d == fresh_cache / "adahvla-jax" / "menagerie" / M.archive_digest() / "unitree_go2"
    mtime = d.stat().st_mtime_ns
    assert M.menagerie_dir("unitree_go2").stat().st_mtime_ns == mtime  # not unpacked again
    assert not list(d.parent.parent.glob(".unpack-*"))  # the temporary folder is gone
    assert mujoco.MjSpec.from_file(str(d / "go2_mjx.xml")).compile().nu == 12
    panda = M.menagerie_dir("franka_emika_panda")
    assert mujoco.MjSpec.from_file(str(panda / "mjx_scene.xml")).compile().nu == 8
    used = M.models_used()
    assert used["unitree_go2"]["source"] == "embedded" and used["unitree_go2"]["path"] == str(d)
    assert len(used["franka_emika_panda"]["digest"]) == 16


@pytest.mark.skipif(not SHARED.is_dir(), reason="../shared/menagerie is not on this machine")
def test_menagerie_root_wins_and_the_digest_says_the_files_are_the_same(fresh_cache, monkeypatch):
    embedded = M.provenance("franka_emika_panda")
    monkeypatch.setenv(M.ROOT_ENV, str(SHARED))
    root = M.provenance("franka_emika_panda")
    assert root["source"] == "MENAGERIE_ROOT" and root["path"] == str(SHARED.resolve() / "franka_emika_panda")
    assert root["digest"] == embedded["digest"]  # the archive holds exactly the loaded files


def test_a_menagerie_root_without_the_robot_is_one_line(fresh_cache, monkeypatch, tmp_path):
    monkeypatch.setenv(M.ROOT_ENV, str(tmp_path))
    with pytest.raises(FileNotFoundError, match="MENAGERIE_ROOT=.* has no unitree_go2/go2_mjx.xml") as e:
        M.menagerie_dir("unitree_go2")
    assert "\n" not in str(e.value)


def test_a_bad_source_and_an_unknown_robot_are_refused(fresh_cache, monkeypatch):
    with pytest.raises(ValueError, match="known: unitree_go2, franka_emika_panda"):
        M.menagerie_dir("spot")
    monkeypatch.setenv(M.SOURCE_ENV, "hub")
    with pytest.raises(ValueError, match="one of: embedded, package"):
        M.menagerie_dir("unitree_go2")


def test_a_half_unpacked_leftover_is_not_taken_for_the_copy(fresh_cache):
    parent = fresh_cache / "adahvla-jax" / "menagerie"
    (parent / ".unpack-crashed" / "unitree_go2").mkdir(parents=True)  # a killed first use
    d = M.menagerie_dir("unitree_go2")
    assert (d / "go2_mjx.xml").is_file() and d.parent.name == M.archive_digest()
