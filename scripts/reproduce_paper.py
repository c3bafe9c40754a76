"""Reproduce the paper's experiments on the logic board, and go beyond them.

Protocol (a), config A: every learner over many seeds; the greedy path from the start is
scored after every real action (first optimal, first held for 500, share optimal at K) and
the behaviour's n_s and l_t are averaged over the last 20 episodes (mu_20, Figs. 10-12).
Protocol (b), 4 x 2 random starts: the share of all 1016 start states whose greedy path is
optimal after K real actions. The predictive learner runs under both readings of its virtual
agent (`virtual_update` "max", the default, and "sarsa"; see learning/agents/predictive.py).
Beyond the paper: the factored and structure learners on 5 x 5 boards with 10 black cells.
Also the sarsa throughput on the logic back end.

Prints one JSON document on stdout (also written to OUT/paper.json), a short table and
progress on stderr, and PNG figures in OUT. Timings depend on the machine's load.

    .venv/bin/python scripts/reproduce_paper.py [--quick] [--seeds N] [--out DIR]
        [--figure-dpi DPI]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import random
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from learning.aco import aco_solve
from learning.agents import AGENTS, make_agent
from learning.board import CONFIG_A_SPEC, CONFIG_A_START, Board, State
from learning.environment import LogicBoard
from learning.metrics import episode_metrics, moving_average
from learning.runs import write_json
from learning.training import (
    EpisodeRecord,
    Trainer,
    first_stable,
    fraction_optimal,
    optimal_at,
)

# (label in the report, agent, parameters): every learner with its defaults, and the
# predictive learner's second reading of the virtual agent.
LEARNERS: dict[str, tuple[str, dict[str, Any]]] = {
    **{name: (name, {}) for name in AGENTS},
    "predictive_sarsa": ("predictive", {"virtual_update": "sarsa"}),
}
MODEL_BASED = ("factored", "structure")  # cheap to score after every change of the model
CHECK_K = (250, 500, 1000, 2000)
B_K = (10, 20, 30, 50, 100, 250, 500, 1000, 2000)
GRID_STEP = 10
CONFIG_A = Board.from_spec(CONFIG_A_SPEC)
START_A = CONFIG_A.reset(CONFIG_A.index(*CONFIG_A_START))


def mu20_at(records: list[EpisodeRecord], field: str, ks: np.ndarray) -> np.ndarray:
    """mu_20 of a per-episode index at each real-action count (NaN before any episode)."""
    done = [r for r in records if r.complete]
    if not done:
        return np.full(len(ks), np.nan)
    ends = np.array([r.real_actions for r in done])
    mu = moving_average([getattr(r, field) for r in done], 20)
    i = np.searchsorted(ends, ks, side="right") - 1
    return np.where(i >= 0, mu[np.maximum(i, 0)], np.nan)


def learner(label: str, board: Board, seed: int) -> Any:
    name, params = LEARNERS[label]
    return make_agent(name, board, seed, **params)


def protocol_a(job: tuple[str, int, int]) -> dict[str, Any]:
    name, seed, actions = job
    agent = learner(name, CONFIG_A, seed)
    q_before = agent.q_matrix() if seed == 0 else None
    records: list[EpisodeRecord] = []
    trainer = Trainer(
        LogicBoard(CONFIG_A),
        agent,
        start=START_A,
        seed=seed,
        check_start=START_A,
        on_episode=[records.append],
    )
    trainer.run(actions)
    grid = np.arange(0, actions + 1, GRID_STEP)
    flips = trainer.loop.flips
    out: dict[str, Any] = {
        "agent": name,
        "seed": seed,
        "first_optimal": trainer.first_optimal,
        "first_stable_500": first_stable(flips, 500, actions),
        "optimal_at": {k: optimal_at(flips, k) for k in CHECK_K if k <= actions},
        "mu20_l_t": mu20_at(records, "l_t", grid).tolist(),
        "mu20_n_s": mu20_at(records, "n_s", grid).tolist(),
        "compute_ms_per_action": 1e3 * trainer.loop.compute_s / actions,
    }
    if seed == 0:
        done = [r for r in records if r.complete]
        out["episodes"] = [[r.real_actions, r.n_s, r.l_t] for r in done]
        if q_before is not None:
            out["q_before"] = q_before.tolist()
            out["q_after"] = agent.q_matrix().tolist()  # type: ignore[union-attr]
    return out


def protocol_b(job: tuple[str, int, int]) -> dict[str, Any]:
    """Share optimal at the K of B_K; model-based learners are checked after every change."""
    name, seed, actions = job
    board = Board(4, 2)
    agent = learner(name, board, seed)
    trainer = Trainer(LogicBoard(board), agent, start=None, seed=seed)
    v_b = trainer.v_b
    at: dict[int, float] = {}
    first_full = None
    if name in MODEL_BASED:
        last, frac = None, 0.0
        for k in range(1, actions + 1):
            trainer.run(k)
            if agent.version != last:
                last, frac = agent.version, fraction_optimal(agent, board, v_b)
            if k in B_K:
                at[k] = frac
            if frac == 1.0 and first_full is None:
                first_full = k
            if first_full is not None and k >= max(kk for kk in B_K if kk <= actions):
                break
        for k in B_K:  # the share cannot change once every start state is optimal
            if k <= actions:
                at.setdefault(k, frac)
    else:
        for k in (k for k in B_K if k <= actions):
            trainer.run(k)
            at[k] = fraction_optimal(agent, board, v_b)
    return {"agent": name, "seed": seed, "fraction_at": at, "first_full": first_full}


def board_5x5(seed: int) -> tuple[Board, State]:
    """10 black cells and a start cell off them, placed at random from the seed."""
    cells = random.Random(seed).sample(range(25), 11)
    board = Board(5, 5, sum(1 << c for c in cells[1:]))
    return board, State(cells[0], board.black)


def five_by_five(job: tuple[str, int]) -> dict[str, Any]:
    """A model-based learner, 5 x 5 board, 10 black cells placed at random, start off them."""
    name, seed = job
    board, start = board_5x5(seed)
    agent = make_agent(name, board, seed)
    trainer = Trainer(LogicBoard(board), agent, start=start, seed=seed, check_start=start)
    trainer.run(100)
    first_100 = trainer.loop.compute_s / 100
    trainer.run(300)
    return {
        "agent": name,
        "seed": seed,
        "board": board.spec(),
        "start": list(board.rc(start.position)),
        "first_optimal": trainer.first_optimal,
        "optimal_at_300": optimal_at(trainer.loop.flips, 300),
        "compute_ms_per_action_first_100": 1e3 * first_100,
        "compute_ms_per_action_300": 1e3 * trainer.loop.compute_s / 300,
    }


def sarsa_speed(actions: int = 100_000) -> float:
    """Real actions per second for sarsa on config A, greedy-path scoring on."""
    agent = make_agent("sarsa", CONFIG_A, 0)
    trainer = Trainer(LogicBoard(CONFIG_A), agent, start=START_A, check_start=START_A)
    t0 = time.perf_counter()
    trainer.run(actions)
    return actions / (time.perf_counter() - t0)


def aco_line(seeds: int) -> dict[str, Any]:
    """l_t of ACS's solution on config A (Euclidean objective), the paper's dotted line."""
    values, times = [], []
    for seed in range(seeds):
        t0 = time.perf_counter()
        result = aco_solve(CONFIG_A, START_A, seed=seed, objective="length")
        times.append(time.perf_counter() - t0)
        values.append(episode_metrics(CONFIG_A, START_A, list(result.order))[1])
    return {"l_t_median": float(np.median(values)), "ms_median": 1e3 * float(np.median(times))}


def stats(values: list[float | None]) -> dict[str, Any]:
    got = [v for v in values if v is not None]
    return {
        "median": float(np.median(got)) if len(got) * 2 > len(values) else None,
        "found": len(got),
        "of": len(values),
    }


def summarise_a(
    results: list[dict[str, Any]], actions: int, labels: list[str] | None = None
) -> dict[str, Any]:
    grid = np.arange(0, actions + 1, GRID_STEP)
    table: dict[str, Any] = {}
    for name in labels or list(LEARNERS):
        rs = [r for r in results if r["agent"] == name]
        l_t = np.array([r["mu20_l_t"] for r in rs])
        n_s = np.array([r["mu20_n_s"] for r in rs])
        at = {k: int(np.searchsorted(grid, k)) for k in (250, 500, 1000) if k <= actions}
        table[name] = {
            "first_optimal": stats([r["first_optimal"] for r in rs]),
            "first_stable_500": stats([r["first_stable_500"] for r in rs]),
            "share_optimal_at": {
                k: float(np.mean([r["optimal_at"][k] for r in rs])) for k in rs[0]["optimal_at"]
            },
            "mu20_l_t_at": {
                k: {"mean": float(np.nanmean(l_t[:, i])), "median": float(np.nanmedian(l_t[:, i]))}
                for k, i in at.items()
            },
            "mu20_n_s_at": {
                k: {"mean": float(np.nanmean(n_s[:, i])), "median": float(np.nanmedian(n_s[:, i]))}
                for k, i in at.items()
            },
            "compute_ms_per_action_median": float(
                np.median([r["compute_ms_per_action"] for r in rs])
            ),
        }
    return table


def summarise_b(
    results: list[dict[str, Any]], actions: int, labels: list[str] | None = None
) -> dict[str, Any]:
    table: dict[str, Any] = {}
    for name in labels or list(LEARNERS):
        rs = [r for r in results if r["agent"] == name]
        table[name] = {
            "share_optimal_at": {
                k: {
                    "median": float(np.median([r["fraction_at"][k] for r in rs])),
                    "min": float(np.min([r["fraction_at"][k] for r in rs])),
                }
                for k in B_K
                if k <= actions
            },
        }
        if name in MODEL_BASED:
            table[name]["first_all_optimal"] = stats([r["first_full"] for r in rs])
            table[name]["first_all_optimal_list"] = sorted(
                r["first_full"] if r["first_full"] is not None else -1 for r in rs
            )
    return table


def summarise_5x5(results: list[dict[str, Any]], name: str) -> dict[str, Any]:
    rs = [r for r in results if r["agent"] == name]
    return {
        "first_optimal": stats([r["first_optimal"] for r in rs]),
        "first_optimal_list": sorted(r["first_optimal"] or -1 for r in rs),
        "share_optimal_at_300": float(np.mean([r["optimal_at_300"] for r in rs])),
        "compute_ms_per_action_first_100_median": float(
            np.median([r["compute_ms_per_action_first_100"] for r in rs])
        ),
        "compute_ms_per_action_first_100_max": float(
            np.max([r["compute_ms_per_action_first_100"] for r in rs])
        ),
    }


def figures(
    out: Path, results: list[dict[str, Any]], actions: int, aco: dict, dpi: int
) -> list[str]:
    from learning.plots import indexes_figure, pyplot, q_figure, save_figure

    plt = pyplot()
    grid = np.arange(0, actions + 1, GRID_STEP)
    by = {(r["agent"], r["seed"]): r for r in results}
    written = []

    def save(fig: Any, name: str) -> None:
        save_figure(fig, out / name, dpi)
        written.append(name)

    ep = np.array(by[("predictive", 0)]["episodes"])
    title = "Fig. 10: indexes of one predictive run (config A, seed 0)"
    save(indexes_figure(ep[:, 0], ep[:, 1], ep[:, 2], title), "fig10_indexes.png")

    for fig_name, key, label in (
        ("fig11_n_s.png", "mu20_n_s", "n_s"),
        ("fig12_l_t.png", "mu20_l_t", "l_t"),
    ):
        fig, ax = plt.subplots(figsize=(7, 4))
        for name, style in (
            ("sarsa_lambda", "--"),
            ("predictive", "-"),
            ("predictive_sarsa", "-."),
        ):
            with warnings.catch_warnings():  # no episode has ended yet at the first points
                warnings.simplefilter("ignore", RuntimeWarning)
                curve = np.nanmean([r[key] for r in results if r["agent"] == name], axis=0)
            ax.plot(grid, curve, style, label=f"{name} (mean mu_20 over seeds)", lw=1.2)
        if key == "mu20_l_t":
            ax.axhline(aco["l_t_median"], ls=":", color="k", label="ACO")
        ax.set_xlabel("real actions")
        ax.set_ylabel(label)
        ax.legend()
        ax.set_title(f"Fig. {fig_name[3:5]}: predictive against SARSA(lambda), config A")
        save(fig, fig_name)

    q = by[("predictive", 0)]
    for fig_name, key, title in (
        ("fig13_q_before.png", "q_before", "before"),
        ("fig14_q_after.png", "q_after", "after"),
    ):
        fig = q_figure(np.array(q[key]), f"Q function {title} learning (predictive, seed 0)", 8)
        save(fig, fig_name)
    return written


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="5 seeds and shorter runs")
    parser.add_argument("--seeds", type=int, help="seeds per learner (default 30, quick 5)")
    parser.add_argument("--out", type=Path, default=Path("out/paper"), help="output folder")
    parser.add_argument("--workers", type=int, default=2, help="processes (spawn)")
    parser.add_argument("--figure-dpi", type=int, default=120, help="PNG resolution")
    args = parser.parse_args()
    seeds = args.seeds or (5 if args.quick else 30)
    actions = 1000 if args.quick else 2000
    args.out.mkdir(parents=True, exist_ok=True)
    labels = list(LEARNERS)

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    jobs_a = [(name, seed, actions) for name in labels for seed in range(seeds)]
    jobs_b = [(name, seed, actions) for name in labels for seed in range(seeds)]
    with mp.get_context("spawn").Pool(args.workers) as pool:
        results_a = []
        for i, r in enumerate(pool.imap_unordered(protocol_a, jobs_a), 1):
            results_a.append(r)
            if i % seeds == 0:
                log(f"protocol (a): {i}/{len(jobs_a)} runs ({time.perf_counter() - t0:.0f} s)")
        results_b = []
        for i, r in enumerate(pool.imap_unordered(protocol_b, jobs_b), 1):
            results_b.append(r)
            if i % seeds == 0:
                log(f"protocol (b): {i}/{len(jobs_b)} runs ({time.perf_counter() - t0:.0f} s)")
        results_5 = pool.map(five_by_five, [(n, s) for n in MODEL_BASED for s in range(seeds)])
        log(f"5x5 factored and structure: {seeds} runs each ({time.perf_counter() - t0:.0f} s)")
    speed = [sarsa_speed() for _ in range(3)]
    aco = aco_line(seeds)
    report = {
        "seeds": seeds,
        "actions": actions,
        "protocol_a_config_A": summarise_a(results_a, actions, labels),
        "protocol_b_4x2_random_starts": summarise_b(results_b, actions, labels),
        "factored_5x5_10_black": summarise_5x5(results_5, "factored"),
        "structure_5x5_10_black": summarise_5x5(results_5, "structure"),
        "sarsa_real_actions_per_s_4x2": {"median_of_3": float(np.median(speed)), "runs": speed},
        "aco_config_A": aco,
        "figures": figures(args.out, results_a, actions, aco, args.figure_dpi),
        "wall_s": time.perf_counter() - t0,
    }
    write_json(args.out / "paper.json", report)
    print(json.dumps(report))
    a = report["protocol_a_config_A"]
    log(f"{'agent':17s} {'first':>6s} {'held':>6s} {'@1000':>6s}  mu20 l_t @250/500/1000 (mean)")
    for name, row in a.items():
        mu = row["mu20_l_t_at"]
        log(
            f"{name:17s} {row['first_optimal']['median'] or -1:6.0f} "
            f"{row['first_stable_500']['median'] or -1:6.0f} "
            f"{row['share_optimal_at'].get(1000, float('nan')):6.2f}  "
            + " / ".join(f"{mu[k]['mean']:.3f}" for k in mu)
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
