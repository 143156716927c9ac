"""The setuid/setgid scan behind the sandbox's file plan: it finds what the worker would see and
skips only folders an empty tmpfs covers (harness.isolation._privileged_files)."""

from __future__ import annotations

import os
import shutil

import pytest

from harness import isolation


@pytest.mark.skipif(shutil.which("find") is None, reason="no find(1) here")
def test_the_scan_finds_setuid_and_setgid_files_and_skips_only_hidden_folders(tmp_path):
    bound, hidden, odd = tmp_path / "lib", tmp_path / "lib" / "site-packages", tmp_path / "lib" / "x[1]*"
    for d in (bound / "sub", hidden / "pkg", odd):
        d.mkdir(parents=True)
    files = {bound / "sub" / "uid": 0o4755, bound / "gid": 0o2755, bound / "plain": 0o755,
             hidden / "pkg" / "uid": 0o4755, odd / "uid": 0o4755, tmp_path / "lib" / "site-packages2": 0o4755}
    for f, mode in files.items():
        f.write_text("")
        os.chmod(f, mode)
    os.symlink(bound / "sub" / "uid", bound / "link")
    found = isolation._privileged_files([str(bound), str(tmp_path / "none")], skip=[str(hidden), str(odd)])
    assert found == sorted([str(bound / "gid"), str(tmp_path / "lib" / "site-packages2"), str(bound / "sub" / "uid")])
    # a bound root inside a hidden folder (numpy's, bound elsewhere) is still scanned
    assert isolation._privileged_files([str(hidden / "pkg")], skip=[str(hidden)]) == [str(hidden / "pkg" / "uid")]
    assert len(isolation._privileged_files([str(bound)])) == 5  # without skip: everything


def test_the_plan_skips_what_it_hides_and_still_covers_every_setuid_file_of_the_bound_system():
    isolation._plan.cache_clear()
    argv, hide = isolation._plan()
    nulls = {argv[i + 2] for i, a in enumerate(argv[:-2]) if a == "--ro-bind" and argv[i + 1] == "/dev/null"}
    roots = [d for d in ("/usr/lib", "/usr/lib64") if os.path.isdir(d) and not os.path.islink(d)]
    assert set(isolation._privileged_files(roots)) <= nulls
