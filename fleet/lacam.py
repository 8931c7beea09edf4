"""LaCAM: a complete search over configurations whose successors PIBT makes, one at a time.

A configuration is one vertex per robot. Each high-level node holds a queue of constraints
("robot i moves to v"), grown lazily a robot at a time; popping one asks PIBT for the rest of the
next configuration. Depth-first over configurations, never visiting one twice, the search finds a
solution whenever one exists and proves there is none when it runs out of configurations
(Okumura, *LaCAM*, AAAI 2023; the configuration generator is PIBT, Okumura et al., AIJ 2022).

``rotations=False`` forbids a cycle of robots each moving into the next one's cell in one step
(swaps are always forbidden): a robot may follow another only along a chain that ends at a cell
being left for good, so every step can be executed through a dependency graph.
"""

from __future__ import annotations

import random
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

NONE = -1


class Pibt:
    """PIBT's one-step planner over a graph's neighbour lists and the robots' distance tables."""

    def __init__(self, nbrs: Sequence[Sequence[int]], dist: Sequence[Sequence[int]], goals: Sequence[int], *,
                 rotations: bool, rng: random.Random) -> None:
        self.nbrs = nbrs
        self.dist = dist
        self.goals = goals
        self.rotations = rotations
        self.rng = rng
        self.goals_hold = True
        """a robot on its goal stays there for good (one-shot planning); lifelong planning sets it
        False: a robot on its goal frees up, and can then be pushed on like any other"""
        size = len(nbrs)
        self.occ_now = [NONE] * size
        self.occ_next = [NONE] * size
        self.q_from: list[int] = []
        self.q_to: list[int] = []

    def step(self, q_from: Sequence[int], order: Sequence[int],
             fixed: Sequence[tuple[int, int]] = (), *, strict: bool = True) -> list[int] | None:
        """The next configuration after ``q_from``: robots in ``order`` (highest priority first),
        each robot ``i`` of ``fixed`` made to move to ``v``; None when there is none that way.

        ``strict=False`` (lifelong planning) keeps a robot that found no way on, where it is, and
        goes on with the others instead of giving up the step."""
        occ_now, occ_next = self.occ_now, self.occ_next
        q_to = [NONE] * len(q_from)
        self.q_from, self.q_to = list(q_from), q_to
        for i, v in enumerate(q_from):
            occ_now[v] = i
        ok = True
        for i, v in fixed:
            j = occ_now[v]
            if occ_next[v] != NONE or (j != NONE and q_to[j] == q_from[i]):
                ok = False  # two constrained robots on one cell, or swapping
                break
            q_to[i] = v
            occ_next[v] = i
        if ok and fixed and not self.rotations:
            ok = not has_rotation(q_from, q_to, occ_now)
        if ok:
            for i in order:
                if q_to[i] == NONE and not self._move(i) and strict:
                    ok = False
                    break
        for v in q_from:
            occ_now[v] = NONE
        for v in q_to:
            if v != NONE:
                occ_next[v] = NONE
        return q_to if ok else None

    def rank(self, i: int, cands: list[int]) -> None:
        """Order robot ``i``'s candidate cells, the one it wants most first: nearest its goal."""
        cands.sort(key=self.dist[i].__getitem__)

    def _move(self, i: int) -> bool:
        q_from, q_to, occ_now, occ_next = self.q_from, self.q_to, self.occ_now, self.occ_next
        here = q_from[i]
        cands = [*self.nbrs[here], here]
        self.rng.shuffle(cands)
        self.rank(i, cands)
        partner = self._swap_partner(i, cands[0])
        if partner != NONE:
            cands.reverse()  # back away first, and pull the partner along behind
        for rank, v in enumerate(cands):
            if occ_next[v] != NONE:
                continue
            j = occ_now[v]
            if j != NONE and q_to[j] == here:
                continue  # a swap
            if j != NONE and j != i and q_to[j] != NONE and not self.rotations and self._closes_cycle(i, j):
                continue
            q_to[i] = v
            occ_next[v] = i
            if j != NONE and j != i and q_to[j] == NONE and not self._move(j):
                continue
            if (rank == 0 and partner != NONE and q_to[partner] == NONE and occ_next[here] == NONE
                    and (self.rotations or not self._closes_cycle(partner, i))):
                q_to[partner] = here
                occ_next[here] = partner
            return True
        q_to[i] = here
        occ_next[here] = i
        return False

    # -- the swap (Okumura, *Engineering LaCAM**, AAMAS 2024): two robots that must pass each other
    # in a corridor, where PIBT alone pushes one back and forth, back out to the nearest branch
    # together, the one behind pulling the other along, so that they can change places there.

    def _swap_partner(self, i: int, best: int) -> int:
        """The robot ``i`` should swap places with, given the cell it wants most; NONE if none."""
        q_from, occ_now = self.q_from, self.occ_now
        here = q_from[i]
        j = occ_now[best]
        if (j != NONE and j != i and self.q_to[j] == NONE and self._swap_needed(i, j, here, best)
                and self._swap_room(best, here)):
            return j
        if best != here:  # a robot behind that would meet i head-on one step on
            for u in self.nbrs[here]:
                k = occ_now[u]
                if (k != NONE and best != q_from[k] and self._swap_needed(k, i, here, best)
                        and self._swap_room(best, here)):
                    return k
        return NONE

    def _side_ways(self, at: int, came: int) -> tuple[int, int]:
        """How many ways lead on from ``at`` other than back to ``came`` (a dead end holding a
        robot on its goal counts as none), and one of them."""
        occ_now, goals = self.occ_now, self.goals
        ways, other = 0, NONE
        for u in self.nbrs[at]:
            k = occ_now[u]
            if u == came or (len(self.nbrs[u]) == 1 and k != NONE and goals[k] == u):
                continue
            ways += 1
            other = u
        return ways, other

    def _swap_needed(self, pusher: int, puller: int, v_pusher: int, v_puller: int) -> bool:
        """Whether ``pusher`` driving ``puller`` ahead of it meets a dead end or no branch before
        they could pass, while both want to go the other's way. Unless goals hold, only for a dead
        end: a robot that reaches its goal on the way frees up there and is pushed on like any
        other (lifelong robots bound for one cell, the one ahead bound for a cell before the
        other's, or the one behind bound for a cell the other must pass back through, were
        swapped back and forth for ever)."""
        d_push, d_pull = self.dist[pusher], self.dist[puller]
        while d_push[v_puller] < d_push[v_pusher]:
            if not self.goals_hold and d_pull[v_puller] == 0:
                return False
            ways, other = self._side_ways(v_puller, v_pusher)
            if ways >= 2:
                return False  # the one ahead can step aside there
            if ways == 0:
                break
            v_pusher, v_puller = v_puller, other
        at_goal = d_push[v_pusher] == 0 and self.goals_hold
        return d_pull[v_pusher] < d_pull[v_puller] and (at_goal or d_push[v_puller] < d_push[v_pusher])

    def _swap_room(self, v_pusher: int, v_puller: int) -> bool:
        """Whether backing out from ``v_puller`` (away from ``v_pusher``) reaches a branch."""
        origin = v_pusher
        while v_puller != origin:
            ways, other = self._side_ways(v_puller, v_pusher)
            if ways >= 2:
                return True
            if ways == 0:
                return False
            v_pusher, v_puller = v_puller, other
        return False

    def _closes_cycle(self, i: int, j: int) -> bool:
        """Whether ``i`` moving into ``j``'s cell closes a rotation: following the moves from ``j``
        (each into the cell of the robot there now) comes back to ``i``'s cell."""
        q_from, q_to, occ_now = self.q_from, self.q_to, self.occ_now
        here = q_from[i]
        for _ in range(len(q_from)):
            w = q_to[j]
            if w == here:
                return True
            k = occ_now[w]
            if k in (NONE, j) or q_to[k] == NONE:
                return False
            j = k
        return False


def has_rotation(q_from: Sequence[int], q_to: Sequence[int], occ_now: Sequence[int]) -> bool:
    """Whether robots (their next cells known) move in a cycle of three or more."""
    state = [0] * len(q_from)  # 0 unseen, 1 on the current walk, 2 done
    for s in range(len(q_from)):
        walk = []
        i = s
        while i != NONE and state[i] == 0 and q_to[i] != NONE and q_to[i] != q_from[i]:
            state[i] = 1
            walk.append(i)
            i = occ_now[q_to[i]]
        if i != NONE and state[i] == 1:
            return True
        for k in walk:
            state[k] = 2
    return False


class _Low:
    __slots__ = ("depth", "where", "who")

    def __init__(self, who: tuple[int, ...], where: tuple[int, ...]) -> None:
        self.who, self.where, self.depth = who, where, len(who)


class _High:
    __slots__ = ("config", "order", "parent", "priority", "tree")

    def __init__(self, config: tuple[int, ...], parent: _High | None, priority: list[float]) -> None:
        self.config = config
        self.parent = parent
        self.priority = priority
        self.order = sorted(range(len(config)), key=priority.__getitem__, reverse=True)
        self.tree: deque[_Low] = deque([_Low((), ())])


@dataclass
class Outcome:
    configs: list[tuple[int, ...]] | None
    """the configurations from the start to the goals; None when none was found"""
    exhausted: bool
    """every reachable configuration was searched: there is no solution"""
    nodes: int


def lacam(nbrs: Sequence[Sequence[int]], starts: Sequence[int], goals: Sequence[int],
          dist: Sequence[Sequence[int]], *, deadline: float, rotations: bool = True, seed: int = 0,
          clock: Callable[[], float] = time.perf_counter) -> Outcome:
    """LaCAM's first solution from ``starts`` to ``goals`` before ``deadline`` (a ``clock`` time)."""
    rng = random.Random(seed)
    pibt = Pibt(nbrs, dist, goals, rotations=rotations, rng=rng)
    goal_config = tuple(goals)
    size = max(len(nbrs), 1)
    root = _High(tuple(starts), None, [d[s] / size for d, s in zip(dist, starts, strict=True)])
    explored = {root.config: root}
    stack = [root]
    agents = len(starts)
    nodes = 0
    while stack:
        nodes += 1
        if nodes % 64 == 1 and clock() > deadline:
            return Outcome(None, False, nodes)
        node = stack[-1]
        if node.config == goal_config:
            configs = []
            at: _High | None = node
            while at is not None:
                configs.append(at.config)
                at = at.parent
            return Outcome(configs[::-1], False, nodes)
        if not node.tree:
            stack.pop()
            continue
        low = node.tree.popleft()
        if low.depth < agents:
            i = node.order[low.depth]
            here = node.config[i]
            cands = [*nbrs[here], here]
            rng.shuffle(cands)
            for v in cands:
                node.tree.append(_Low((*low.who, i), (*low.where, v)))
        nxt = pibt.step(node.config, node.order, tuple(zip(low.who, low.where, strict=True)))
        if nxt is None:
            continue
        config = tuple(nxt)
        known = explored.get(config)
        if known is not None:
            stack.append(known)
            continue
        priority = [p + 1 if v != g else p - int(p)
                    for p, v, g in zip(node.priority, config, goals, strict=True)]
        child = _High(config, node, priority)
        explored[config] = child
        stack.append(child)
    return Outcome(None, True, nodes)
