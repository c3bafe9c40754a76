"""Ant Colony System (Dorigo & Gambardella 1997), the paper's reference solver.

Like the paper's, it solves the black-cells-only sub-task: a path from the start cell
through every black cell of one configuration, never landing on a white cell. The default
objective is the learner's return (squared step costs, heuristic eta = 1 / d**2), so its
answers compare with `learning.exact`'s optimum directly; `objective="length"` uses
Euclidean steps instead.

The ants move in lock-step, as in the 1997 paper's pseudo-code: at every construction step
all m ants choose their next cell from the same pheromone, then each applies the local
update to the edge it took (an edge taken by c ants is updated c times). The pseudo-random
proportional rule draws a sample proportional to w = tau * eta**beta as the argmax of
w / E with E ~ Exp(1) (an exponential race, the same distribution as a roulette wheel),
so one argmax serves exploiting and exploring ants alike. Pheromone is symmetric.

Parameter names: `rho` is the global evaporation (the 1997 paper's alpha), `xi` the local
one (its rho); TASK.md sets both, and alpha, to 0.1.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from learning.board import Board, State
from learning.exact import Objective, as_state, objective_cost

if TYPE_CHECKING:
    from learning.task import Task

# Random numbers are drawn in blocks of iterations holding about this many floats.
_RANDOM_BLOCK = 1 << 17


@dataclass(frozen=True)
class AcoResult:
    """Best path found: visiting order (start excluded), its cost, and the (1-based)
    iteration that first found it."""

    order: tuple[int, ...]
    cost: float
    iteration_found: int


@dataclass(frozen=True)
class AcsParams:
    """TASK.md's settings: m = 10 ants, beta = 2, q0 = 0.9, rho = xi = 0.1, 500 iterations."""

    ants: int = 10
    beta: float = 2.0
    q0: float = 0.9
    rho: float = 0.1
    xi: float = 0.1
    iterations: int = 500

    def __post_init__(self) -> None:
        if self.ants < 1 or self.iterations < 1:
            raise ValueError("ants and iterations must be at least 1")
        if not (0 <= self.q0 <= 1 and 0 < self.rho <= 1 and 0 <= self.xi <= 1):
            raise ValueError("need 0 <= q0 <= 1, 0 < rho <= 1 and 0 <= xi <= 1")


def nearest_neighbour_cost(cost: np.ndarray) -> float:
    """Greedy path cost from node 0 through all others (lowest index on ties): ACS's L_nn."""
    n = len(cost)
    left = list(range(1, n))
    cur, total = 0, 0.0
    while left:
        nxt = min(left, key=lambda j: cost[cur, j])
        total += float(cost[cur, nxt])
        left.remove(nxt)
        cur = nxt
    return total


def acs(cost: np.ndarray, params: AcsParams, rng: np.random.Generator) -> AcoResult:
    """ACS on an open path from node 0 through nodes 1..n-1 of a symmetric cost matrix.

    Returns node indices; `aco_solve` maps them back to cells. Every array op below acts
    on all ants at once; the loops run over iterations and construction steps only.
    """
    cost = np.asarray(cost, dtype=float)
    n = len(cost)
    k = n - 1
    if k == 0:
        return AcoResult((), 0.0, 0)
    m = params.ants
    off = ~np.eye(n, dtype=bool)
    eta_beta = np.zeros((n, n))
    eta_beta[off] = np.maximum(cost[off], 1e-12) ** -params.beta
    eta_beta[:, 0] = 0.0  # node 0 is the start: never a target
    # the 1997 paper's tau0 = 1 / (n * L_nn), n the number of edges of a solution (k here)
    tau0 = 1.0 / (k * max(nearest_neighbour_cost(cost), 1e-12))
    # Pheromone lives in `excess` = (tau - tau0) * eta**beta (flat), so that the local update
    # tau <- (1 - xi) tau + xi tau0 is one multiplication; w = tau * eta**beta is the weight
    # of the proportional rule.
    w0 = (tau0 * eta_beta).reshape(-1)
    excess = np.zeros(n * n)
    w = w0.reshape(n, n).copy()
    w_flat = w.reshape(-1)
    local_keep = (1.0 - params.xi) ** np.arange(m + 1)  # an edge crossed c times
    global_keep = np.ones(n * n)
    global_deposit = np.zeros(n * n)
    cost_flat = cost.reshape(-1)
    unvisited0 = np.ones((m, n))
    unvisited0[:, 0] = 0.0
    unvisited = np.empty_like(unvisited0)
    unvisited_flat = unvisited.reshape(-1)
    ant_row = np.arange(m) * n
    score = np.empty((m, n))
    # edges[step, :m]: each ant's edge as from * n + to; edges[step, m:]: the same reversed,
    # so that one bincount counts every undirected edge's crossings.
    edges = np.zeros((k, 2 * m), dtype=np.intp)
    steps = [(step, edges[step], edges[step, :m], edges[step, m:]) for step in range(k)]
    last = k - 1
    origin = np.zeros(m, dtype=np.intp)
    cur_n_buf = np.zeros(m, dtype=np.intp)
    n_int = np.intp(n)
    n_edges = n * n
    w_start = w[0]
    multiply, add, bincount, copyto = np.multiply, np.add, np.bincount, np.copyto
    best_cost = np.inf
    best_order = np.zeros(0, dtype=np.intp)
    found = iteration = 0
    choices = max(k - 1, 1)  # the last step is forced: one node is left
    block = max(1, _RANDOM_BLOCK // (choices * m * n))
    for first_it in range(0, params.iterations, block):
        its = min(block, params.iterations - first_it)
        # race[it, step, ant, node]: 1 for an exploiting ant (probability q0), 1/E with
        # E ~ Exp(1) for an exploring one.
        race = np.ones((its, choices, m, n))
        explore = rng.random((its, choices, m)) >= params.q0
        race[explore] = 1.0 / rng.standard_exponential((int(explore.sum()), n))
        for race_it in race:
            copyto(unvisited, unvisited0)
            cur = cur_n = origin
            for step, edge, forward, backward in steps:
                if step == last:
                    nxt = unvisited.argmax(axis=1)
                else:
                    if step:
                        w.take(cur, 0, score)
                        multiply(score, race_it[step], score)
                        multiply(score, unvisited, score)
                    else:
                        multiply(w_start, race_it[0], score)
                    nxt = score.argmax(axis=1)
                    unvisited_flat[ant_row + nxt] = 0.0
                add(cur_n, nxt, forward)
                multiply(nxt, n_int, cur_n_buf)
                add(cur_n_buf, cur, backward)
                multiply(excess, local_keep.take(bincount(edge, None, n_edges)), excess)
                if step != last:  # after the last step the global update comes first
                    add(w0, excess, w_flat)
                cur, cur_n = nxt, cur_n_buf
            iteration += 1
            # reversed edges cost the same (symmetric), and summing all is cheaper than a slice
            lengths = cost_flat.take(edges).sum(axis=0)[:m]
            ant = int(lengths.argmin())
            if lengths[ant] < best_cost:
                best_cost = float(lengths[ant])
                best_order = edges[:, ant] % n
                best_edges = edges[:, [ant, m + ant]].reshape(-1)
                global_keep.fill(1.0)
                global_keep[best_edges] = 1.0 - params.rho
                global_deposit.fill(0.0)
                global_deposit[best_edges] = (
                    params.rho
                    * (1.0 / max(best_cost, 1e-12) - tau0)
                    * eta_beta.reshape(-1)[best_edges]
                )
                found = iteration
            # global update on the best-so-far path: tau <- (1 - rho) tau + rho / L_best
            multiply(excess, global_keep, excess)
            add(excess, global_deposit, excess)
            add(w0, excess, w_flat)
    return AcoResult(tuple(int(x) for x in best_order), best_cost, found)


def aco_solve(
    board: Board,
    start: int | State,
    *,
    seed: int,
    objective: Objective = "return",
    params: AcsParams | None = None,
    task: Task | None = None,
) -> AcoResult:
    """ACS on the black cells of one configuration; `order` holds cell indices.

    `cost` is the sum of squared steps (or of the task's cost table: minus the return) or
    the Euclidean length. An asymmetric table is fine: path lengths follow the direction
    travelled; only the pheromone stays undirected.
    """
    state = as_state(board, start)
    cells = board.black_cells(state.black)
    nodes = np.array([state.position, *cells])
    cost = objective_cost(board, objective, task)[np.ix_(nodes, nodes)]
    result = acs(cost, params or AcsParams(), np.random.default_rng(seed))
    return AcoResult(
        tuple(int(nodes[i]) for i in result.order), result.cost, result.iteration_found
    )
