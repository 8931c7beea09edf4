"""The paper's 16-case turn table and the decoder built on it."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from gridcourier.decoder import Move, decode, decode_steps, heading_after, turn_for
from gridcourier.grid import Direction, directions_to_cells, step

L, U, R, D = Direction.LEFT, Direction.UP, Direction.RIGHT, Direction.DOWN

# The paper's table: previous heading x next direction -> move(s), with D = previous - next.
TABLE = [
    (L, L, []), (L, U, [Move.RIGHT]), (L, R, [Move.U_TURN]), (L, D, [Move.LEFT]),
    (U, L, [Move.LEFT]), (U, U, []), (U, R, [Move.RIGHT]), (U, D, [Move.U_TURN]),
    (R, L, [Move.U_TURN]), (R, U, [Move.LEFT]), (R, R, []), (R, D, [Move.RIGHT]),
    (D, L, [Move.RIGHT]), (D, U, [Move.U_TURN]), (D, R, [Move.LEFT]), (D, D, []),
]


@pytest.mark.parametrize(("previous", "nxt", "turns"), TABLE)
def test_all_16_rows_of_the_paper_table(previous: Direction, nxt: Direction, turns: list[Move]) -> None:
    assert decode([nxt], previous) == [*turns, Move.FORWARD]
    assert (turn_for(previous, nxt) is None) == (turns == [])
    d = int(previous) - int(nxt)
    expected = {0: None, -1: Move.RIGHT, 3: Move.RIGHT, 1: Move.LEFT, -3: Move.LEFT,
                2: Move.U_TURN, -2: Move.U_TURN}[d]
    assert turn_for(previous, nxt) is expected


def test_first_move_is_emitted_and_nothing_is_read_past_the_end() -> None:
    # The paper's loop skipped the first direction and compared the last with a missing one.
    assert decode([R], R) == [Move.FORWARD]
    assert decode([D, D], R) == [Move.RIGHT, Move.FORWARD, Move.FORWARD]
    assert decode([], U) == []


def test_decode_steps_tag_their_direction() -> None:
    steps = decode_steps([R, D], R)
    assert [(s.move, s.index) for s in steps] == [(Move.FORWARD, 0), (Move.RIGHT, 1), (Move.FORWARD, 1)]


@given(st.lists(st.sampled_from(list(Direction)), max_size=40), st.sampled_from(list(Direction)))
def test_replaying_decoded_moves_visits_exactly_the_plan_cells(dirs: list[Direction],
                                                               heading: Direction) -> None:
    cell, facing = (50, 50), heading
    visited = [cell]
    for move in decode(dirs, heading):
        if move is Move.FORWARD:
            cell = step(cell, facing)
            visited.append(cell)
        else:
            facing = heading_after(facing, move)
    assert visited == directions_to_cells((50, 50), dirs)
    if dirs:
        assert facing == dirs[-1]


def test_right_turns_go_clockwise() -> None:
    assert [heading_after(h, Move.RIGHT) for h in (L, U, R, D)] == [U, R, D, L]
    assert [heading_after(h, Move.LEFT) for h in (L, U, R, D)] == [D, L, U, R]
