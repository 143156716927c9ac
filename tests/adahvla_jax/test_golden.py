"""Golden outcomes (tests/golden): each world's pinned evaluation gives, rollout for rollout, the
stored status, success, decision count and goals reached. A failure here means behaviour changed;
if that was meant, re-pin with ``python -m tests.golden NAME`` and commit the new file with it."""

import json

import pytest

from tests import golden


@pytest.mark.parametrize("name", sorted(golden.PINNED))
def test_pinned_outcomes_are_unchanged(name):
    stored = json.loads(golden.path(name).read_text())
    fresh = golden.outcomes(name)
    changed = [(s, f) for s, f in zip(stored, fresh) if s != f]
    assert len(fresh) == len(stored) and not changed, (
        f"{name}: {len(changed)} of {len(stored)} pinned rollouts changed, first: {changed[:1]}; if the change "
        f"is deliberate, re-pin: python -m tests.golden {name}")
    # the pinned draws are not all alike: the pin can tell two rollouts apart
    assert len({(r["success"], r["decisions"]) for r in stored}) > 1
