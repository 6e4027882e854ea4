"""The reference SC-A*: Algorithm 2 of the paper written literally in pure Python.

It checks the semantic constraint cell by cell for every generated state inside the search
loop (``ValidSemanticConstraints``), as the paper does, with the map as nested Python lists.
It shares only the footprint rasterization with planning/ (the offsets of the cells under the
tracks and the body at each heading, computed once per heading, which is generous to it), so
that both solve exactly the same problem and must find the same path cost.
"""

from __future__ import annotations

import heapq
import math

from core.classes import UNKNOWN
from core.gridmap import SemanticGridMap
from planning.primitives import MOVE_DX, MOVE_DY, Costs
from planning.robot import Robot, difference, footprint, heading_angle, swept_footprint


class LiteralSCAStar:
    """``SC_A_Star(G, s0, sn, L, W, w_t)`` with states ``(x, y, theta_index)`` in cells."""

    def __init__(
        self,
        grid: SemanticGridMap,
        robot: Robot,
        costs: Costs,
        *,
        check_turn_sweep: bool = True,
        turn_zone: list[str] | None = None,
    ) -> None:
        self.G = grid.classes.tolist()
        self.ny, self.nx = grid.shape
        self.res = grid.resolution
        self.costs = costs
        self.check_turn_sweep = check_turn_sweep
        table = grid.class_table
        self.S0 = table.id("background")
        self.S1 = table.id("furrow")
        self.S3 = table.id("paved_path")
        self.turn_zone = None if not turn_zone else {table.id(n) for n in turn_zone}
        self.grids = []
        self.swept = []
        for h in range(8):
            track, body = footprint(robot, self.res, heading_angle(h))
            self.grids.append((track.tolist(), difference(body, track).tolist()))
            track, body = swept_footprint(robot, self.res, h)
            self.swept.append((track.tolist(), difference(body, track).tolist()))

    def get_semantic(self, x: int, y: int) -> int:
        if 0 <= x < self.nx and 0 <= y < self.ny:
            return self.G[y][x]
        return UNKNOWN

    def valid_semantic_constraints(self, x: int, y: int, grids: tuple[list, list]) -> bool:
        """Lines 34-47 of Algorithm 2: tracks on S1 or S3, no S0 under the vehicle (unknown forbidden)."""
        track, body = grids
        for dy, dx in track:  # verify track restraint
            s = self.get_semantic(x + dx, y + dy)
            if s != self.S1 and s != self.S3:
                return False
        for dy, dx in body:  # verify vehicle restraint
            s = self.get_semantic(x + dx, y + dy)
            if s == self.S0 or s == UNKNOWN:
                return False
        return True

    def possible_actions(self, state: tuple[int, int, int]) -> list[tuple[tuple[int, int, int], float, bool]]:
        """(next state, cost, is turn) for forward, backward, turn left, turn right."""
        x, y, h = state
        c = self.costs
        return [
            ((x + MOVE_DX[h], y + MOVE_DY[h], h), c.move_cost(h, self.res, False), False),
            ((x - MOVE_DX[h], y - MOVE_DY[h], h), c.move_cost(h, self.res, True), False),
            ((x, y, (h + 1) % 8), c.turn, True),
            ((x, y, (h - 1) % 8), c.turn, True),
        ]

    def euclidean_distance(self, a: tuple[int, int, int], b: tuple[int, int, int]) -> float:
        return self.costs.step * math.sqrt(float((a[1] - b[1]) ** 2 + (a[0] - b[0]) ** 2)) * self.res

    def turn_allowed(self, state: tuple[int, int, int], nxt: tuple[int, int, int]) -> bool:
        x, y, h = state
        if self.turn_zone is not None and self.get_semantic(x, y) not in self.turn_zone:
            return False
        low = h if nxt[2] == (h + 1) % 8 else nxt[2]
        return not self.check_turn_sweep or self.valid_semantic_constraints(x, y, self.swept[low])

    def search(self, s0: tuple[int, int, int], sn: tuple[int, int, int]) -> tuple[list | None, float, int]:
        """Returns ``(path of states, cost, expansions)``; ``(None, inf, expansions)`` if no path."""
        pending: list = []
        in_pending: set = set()
        visited: set = set()
        g_score = {s0: 0.0}
        last_state: dict = {}
        h0 = self.euclidean_distance(s0, sn)
        heapq.heappush(pending, (h0, h0, s0))
        in_pending.add(s0)
        expansions = 0
        while pending:
            _, _, sk = heapq.heappop(pending)
            if sk in visited:  # heapq has no decrease-key: skip the stale copies
                continue
            in_pending.discard(sk)
            if sk == sn:
                return self.reconstruct_path(last_state, sk), g_score[sk], expansions
            visited.add(sk)
            expansions += 1
            for nxt, cost, is_turn in self.possible_actions(sk):
                if nxt in visited:
                    continue
                if not self.valid_semantic_constraints(nxt[0], nxt[1], self.grids[nxt[2]]):
                    continue
                if is_turn and not self.turn_allowed(sk, nxt):
                    continue
                tentative = g_score[sk] + cost
                if nxt not in in_pending or tentative < g_score[nxt]:
                    last_state[nxt] = sk
                    g_score[nxt] = tentative
                    h = self.euclidean_distance(nxt, sn)
                    heapq.heappush(pending, (tentative + h, h, nxt))
                    in_pending.add(nxt)
        return None, math.inf, expansions

    @staticmethod
    def reconstruct_path(last_state: dict, state: tuple[int, int, int]) -> list:
        path = [state]
        while state in last_state:
            state = last_state[state]
            path.append(state)
        return path[::-1]
