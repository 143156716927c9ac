import json

import pytest

from adapt.cli import check_suite_version


def test_resume_refuses_a_run_of_another_suite_version(tmp_path):
    check_suite_version(tmp_path, "navila-lh/3")  # a new run folder: nothing to compare
    c00 = tmp_path / "restart_0" / "adapt" / "c00"
    c00.mkdir(parents=True)
    (c00 / "results.json").write_text(json.dumps({"suite": "navila-lh/2"}))
    with pytest.raises(ValueError, match="navila-lh/2"):
        check_suite_version(tmp_path, "navila-lh/3")
    check_suite_version(tmp_path, "navila-lh/2")
