"""The grid MDP both learners see, as lookup tables so that many agents can step at once.

States are cell indices ``row * cols + col``; actions are the four directions (0 LEFT, 1 UP,
2 RIGHT, 3 DOWN).

Reward design (it decides optimality as much as the algorithm does):

=====================  ==========  ================================================
transition             reward      effect
=====================  ==========  ================================================
move to a free cell    -1          one step of cost
bump a wall/obstacle   -2          the robot stays where it was
enter the destination  -1          the episode ends (terminal, value 0)
=====================  ==========  ================================================

Every move costs the same and nothing is paid for arriving, so an episode's return is minus the
number of moves taken (minus one more per bump): maximising return *is* finding the shortest
collision-free path. On a course that asks for clearance (:mod:`rl.clearance`) a move into a cell
near an obstacle costs more by that cell's clearance cost (and a bump more still): maximising
return is then finding the cheapest route, the one that keeps its distance where there is room.

Starting the values at 0, above every true value, makes the learners optimistic, so they keep
trying untried moves instead of settling on the first path that works (the flaw of the sparse
0/+1 reward).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gridcourier.grid import Cell, Course
from gridcourier.rl.clearance import WEIGHT, cell_costs, route_cost

STEP_REWARD = -1.0
BUMP_REWARD = -2.0

_DR = np.array([0, -1, 0, 1])
_DC = np.array([-1, 0, 1, 0])


#: Values this close to the best (a share of it) count as a tie in :meth:`GridMDP.straightest_path`.
TIE_SHARE = 1e-4


@dataclass(frozen=True)
class GridMDP:
    """Transition, reward and termination tables of a course, indexed ``[state, action]``."""

    course: Course
    next_state: np.ndarray
    """int64 (S, 4): the state reached by each action."""
    reward: np.ndarray
    """float32 (S, 4): the reward of each action."""
    terminal: np.ndarray
    """bool (S, 4): whether the action enters the destination."""
    free: np.ndarray
    """bool (S,): whether the state is a free cell."""
    costs: np.ndarray | None = None
    """float64 (rows, cols): each cell's clearance cost (:mod:`rl.clearance`), None without one."""

    @classmethod
    def from_course(cls, course: Course) -> GridMDP:
        """Build the tables for ``course``."""
        rows, cols = course.rows, course.cols
        free = np.ones((rows, cols), dtype=bool)
        for r, c in course.obstacles:
            free[r, c] = False
        rr, cc = np.divmod(np.arange(rows * cols), cols)
        nr = rr[:, None] + _DR[None, :]
        nc = cc[:, None] + _DC[None, :]
        inside = (nr >= 0) & (nr < rows) & (nc >= 0) & (nc < cols)
        nr_c = np.clip(nr, 0, rows - 1)
        nc_c = np.clip(nc, 0, cols - 1)
        ok = inside & free[nr_c, nc_c]
        here = np.arange(rows * cols)[:, None]
        next_state = np.where(ok, nr_c * cols + nc_c, here).astype(np.int64)
        costs = cell_costs(course)
        if costs is None:
            reward = np.where(ok, STEP_REWARD, BUMP_REWARD).astype(np.float32)
        else:  # a bump stays below the dearest move
            entered = costs.ravel()[next_state]
            reward = np.where(ok, STEP_REWARD - entered, BUMP_REWARD - WEIGHT).astype(np.float32)
        terminal = next_state == course.destination[0] * cols + course.destination[1]
        terminal &= ok
        return cls(course, next_state, reward, terminal, free.ravel(), costs)

    def path_cost(self, path: list[Cell] | None) -> float | None:
        """What ``path`` costs (:func:`rl.clearance.route_cost`); None without a path or without
        clearance (the length says it all then)."""
        if path is None or self.costs is None:
            return None
        return route_cost(self.course, path, self.costs)

    @property
    def n_states(self) -> int:
        """Number of states (cells, obstacles included)."""
        return self.course.rows * self.course.cols

    def index(self, cell: Cell) -> int:
        """The state index of ``cell``."""
        return cell[0] * self.course.cols + cell[1]

    def cell(self, state: int) -> Cell:
        """The cell of state index ``state``."""
        return divmod(int(state), self.course.cols)

    @property
    def source(self) -> int:
        """State index of the source."""
        return self.index(self.course.source)

    @property
    def destination(self) -> int:
        """State index of the destination."""
        return self.index(self.course.destination)

    def straight_run_values(self, gamma: float) -> np.ndarray:
        """Each state's return on a straight run to the destination with no obstacles in the way:
        ``-d`` discounted, ``d`` the Manhattan distance, float32 (S,). No path is shorter, so this is
        an upper bound of every true value. It uses the destination's coordinates only, never the
        obstacles or a planner's answer. Q-learning starts its values here; the DQN shapes its
        reward with it (:meth:`shaping`)."""
        rows, cols = self.course.rows, self.course.cols
        r, c = np.divmod(np.arange(rows * cols), cols)
        d = np.abs(r - self.course.destination[0]) + np.abs(c - self.course.destination[1])
        # by the Q-learning update's own float32 arithmetic, so that a move straight on to a cell
        # whose value is still its start value gives exactly the start value back: no rounding
        # moves a value, so none sets off a wave of changes a float32 ulp high
        by_distance = np.zeros(rows + cols, dtype=np.float32)
        step_reward, discount = np.float32(STEP_REWARD), np.float32(gamma)
        for i in range(1, rows + cols):
            by_distance[i] = step_reward + discount * by_distance[i - 1]
        return by_distance[d]

    def shaping(self, gamma: float) -> np.ndarray:
        """The shaping term ``gamma * phi(s') - phi(s)`` of every (state, action), float32 (S, 4).

        The potential ``phi`` is :meth:`straight_run_values`: what the Manhattan distance ``m`` to
        the destination would be worth if it were the true distance, ``-(1 - gamma**m) / (1 - gamma)``
        (``-m`` at gamma 1). Added to the reward it cannot change which policy is optimal (Ng, Harada
        and Russell 1999), and it never looks at the obstacles, so it is no planner. The shaped
        values, ``(gamma**d - gamma**m) / (1 - gamma)`` on the optimal path of length ``d >= m``, are
        never above 0: values that start at 0 stay optimistic. (``phi = -m`` with gamma below 1 makes
        the shaped values of far cells positive, and a learner starting at 0 under-explores them.)
        """
        phi = self.straight_run_values(gamma).astype(np.float64)
        return (gamma * phi[self.next_state] - phi[:, None]).astype(np.float32)

    def free_states(self) -> np.ndarray:
        """Indices of the free states other than the destination (valid episode starts)."""
        states = np.flatnonzero(self.free)
        return states[states != self.destination]

    def straightest_path(self, q: np.ndarray) -> list[Cell] | None:
        """The greedy walk of the values ``q`` (states x 4) from the source, keeping the direction
        where moves tie for the best value; None if it bumps or revisits, so never arrives.

        Equally short ways on are common on open floors; of them, the one that keeps the robot's
        direction has fewer turns, and a turn costs a real robot more accuracy than a straight
        cell. A tie is a value within ``TIE_SHARE`` of the best: the learner stops once its path
        is stable, before equally good values agree to the last digit (a few millionths apart),
        while a way on that is longer by the two moves a grid detour costs is worth a few
        ten-thousandths less or more, even on the largest courses. The walk is used only when it
        is no longer than the plain argmax walk, so a tie misjudged costs nothing.
        """
        straight = self._walk(q, TIE_SHARE)
        plain = self.argmax_path(q)
        if straight is None or plain is None:
            return straight or plain
        if self.costs is not None:  # near ties are real with clearance costs: no dearer than plain
            dear, cheap = self.path_cost(straight), self.path_cost(plain)
            return straight if dear is not None and cheap is not None and dear <= cheap + 1e-9 else plain
        return straight if len(straight) <= len(plain) else plain

    def argmax_path(self, q: np.ndarray) -> list[Cell] | None:
        """The plain greedy walk of the values ``q`` (the learner's stop rule watches its length)."""
        return self._walk(q, 0.0)

    def _walk(self, q: np.ndarray, tie_share: float) -> list[Cell] | None:
        state, goal = self.source, self.destination
        seen = {state}
        path = [state]
        last = -1
        while state != goal:
            row = q[state]
            action = int(row.argmax())
            if (last >= 0 and last != action and row[action] - row[last] <= tie_share * abs(row[action])
                    and self.next_state[state, last] != state):  # never into a wall (a bump)
                action = last
            state = int(self.next_state[state, action])
            last = action
            if state in seen:
                return None
            seen.add(state)
            path.append(state)
        return [self.cell(s) for s in path]

    def greedy_path(self, actions: np.ndarray) -> list[Cell] | None:
        """Follow ``actions[state]`` from the source; the cells to the destination, or None.

        None means the policy bumps a wall or revisits a cell, so it never arrives.
        """
        nxt = self.next_state[np.arange(self.n_states), actions].tolist()
        state, goal = self.source, self.destination
        seen = {state}
        path = [state]
        while state != goal:
            state = nxt[state]
            if state in seen:
                return None
            seen.add(state)
            path.append(state)
        return [self.cell(s) for s in path]
