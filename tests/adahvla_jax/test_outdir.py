"""check_out_dir: what the CLIs' --out refuses before anything is written."""

import pytest

from adahvla_jax.outdir import check_out_dir


def test_refuses_empty_files_and_paths_under_files(tmp_path):
    f = tmp_path / "results.json"
    f.write_text("{}")
    for bad, word in [("", "empty"), ("  ", "empty"), (str(f), "is a file"), (str(f / "run"), "which is a file"),
                      (str(f / "a" / "b"), "which is a file")]:
        with pytest.raises(ValueError, match=word) as e:
            check_out_dir(bad)
        assert "\n" not in str(e.value) and repr(bad.strip() or bad)[1:-1] in str(e.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.json"]  # nothing was created


def test_accepts_new_and_existing_folders(tmp_path):
    assert check_out_dir(tmp_path) == tmp_path
    assert check_out_dir(str(tmp_path / "new" / "run")) == tmp_path / "new" / "run"
    assert not (tmp_path / "new").exists()
