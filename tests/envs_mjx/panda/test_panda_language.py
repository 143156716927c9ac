"""The table-top instruction language reads every suite instruction back into its stages."""

import pytest

from envs_mjx.panda import language, suite


@pytest.mark.parametrize("name", suite.SUITES)
def test_every_instruction_parses_into_its_stages(name):
    for inst in suite.load(name)["instances"]:
        clauses = language.parse(inst["instruction"])
        assert len(clauses) == len(inst["stages"]), inst["instruction"]
        for c, st in zip(clauses, inst["stages"]):
            goal = st["goal"][0]
            if goal[0] in ("Open", "Closed"):
                assert c.kind == ("open" if goal[0] == "Open" else "close")
            elif goal[0] == "Not" and len(st["goal"]) == 1:  # "take the X off the plate"
                assert (c.kind, c.subject, c.place, c.relation) == ("place", goal[1][1], language.TABLE, "off")
            else:
                assert (c.kind, c.subject, c.place, c.relation) == ("place", goal[1], goal[2], goal[0].lower())


def test_unknown_and_ambiguous_text():
    assert language.parse_clause("dance a little").kind == "unknown"
    assert language.parse_clause("pick up the apple").kind == "unknown"  # no place: not a whole skill
    c = language.parse_clause("retry 2: put the blue block on the red block")
    assert (c.subject, c.place, c.relation) == ("blue block", "red block", "on")
    assert language.split_clauses("Open the drawer, put the egg in the drawer, then close the drawer.") == [
        "Open the drawer", "put the egg in the drawer", "close the drawer"]
