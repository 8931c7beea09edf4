"""The plan message: the paper's bare array and the full form, with clear errors."""

from __future__ import annotations

import json

import pytest
from hypothesis import given
from hypothesis import strategies as st

from gridcourier.errors import PlanError
from gridcourier.grid import Course, Direction
from gridcourier.protocol import MAX_PLAN_MOVES, PROTOCOL_VERSION, Plan

COURSE = Course(rows=3, cols=3, source=(0, 0), destination=(2, 2), obstacles=frozenset({(1, 1)}))


def test_bare_paper_array_with_strings_or_integers() -> None:
    a = Plan.from_json('{"array": ["2", "2", "3", "3"]}')
    b = Plan.from_json('{"array": [2, 2, 3, 3]}')
    assert a.directions == b.directions == (Direction.RIGHT, Direction.RIGHT, Direction.DOWN, Direction.DOWN)
    assert a.array == ["2", "2", "3", "3"]


def test_full_plan_round_trips() -> None:
    plan = Plan(directions=(Direction.RIGHT, Direction.RIGHT, Direction.DOWN, Direction.DOWN),
                robot_id="r1", course=COURSE, start=(0, 0), heading=Direction.RIGHT, algo="q",
                created_at="2026-12-13T00:00:00Z", revision=3)
    data = json.loads(plan.to_json())
    assert next(iter(data)) == "array" and data["version"] == PROTOCOL_VERSION
    assert Plan.from_dict(data) == plan


@given(st.lists(st.sampled_from(list(Direction)), max_size=50))
def test_encode_decode_round_trip(dirs: list[Direction]) -> None:
    plan = Plan(directions=tuple(dirs), start=(0, 0))
    assert Plan.from_json(plan.to_json()).directions == tuple(dirs)


@pytest.mark.parametrize(("payload", "message"), [
    ("[1, 2]", "a plan must be a JSON object, got list"),
    ("{}", "plan is missing field 'array'"),
    ('{"array": "2233"}', "plan array must be a list of direction codes, got str"),
    ('{"array": ["4"]}', "plan array[0] is not a direction code 0-3: '4'"),
    ('{"array": [1, -1]}', "plan array[1] is not a direction code 0-3: -1"),
    ('{"array": [1.0]}', "plan array[0] must be 0-3 as a digit string or integer, got 1.0"),
    ('{"array": [true]}', "plan array[0] must be 0-3"),
    ('{"array": [], "extra": 1}', "plan has unknown field 'extra'"),
    ('{"array": [], "version": 9}', "plan version 9 is not supported"),
    ('{"array": [], "revision": "2"}', "plan revision must be an integer"),
    ('{"array": [], "start": [0]}', "plan start must be a [row, col] pair of integers"),
    ('{"array": [], "heading": 7}', "plan heading: direction must be 0-3"),
    ("not json", "plan is not valid JSON"),
])
def test_bad_plans_are_rejected_with_a_reason(payload: str, message: str) -> None:
    with pytest.raises(PlanError) as info:
        Plan.from_json(payload)
    assert message in str(info.value)


def test_plan_must_fit_its_course() -> None:
    course = COURSE.to_dict()
    with pytest.raises(PlanError, match=r"move 1 \(DOWN\) from \[0, 1\] enters obstacle \[1, 1\]"):
        Plan.from_dict({"array": ["2", "3"], "course": course})
    with pytest.raises(PlanError, match="leaves the grid"):
        Plan.from_dict({"array": ["1"], "course": course})
    with pytest.raises(PlanError, match="plan course: rows must be between"):
        Plan.from_dict({"array": [], "course": course | {"rows": 0}})


def test_oversized_plans_are_rejected() -> None:
    with pytest.raises(PlanError, match=f"the most is {MAX_PLAN_MOVES}"):
        Plan.from_dict({"array": ["0"] * (MAX_PLAN_MOVES + 1)})
