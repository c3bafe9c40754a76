"""The learning core's figures, shared by `minarm train` run folders and the paper script.

matplotlib is imported on first use with the Agg back end (no display, no GUI toolkit), so
`import learning` stays numpy-only and fast.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from learning.metrics import moving_average
from learning.runs import write_atomic

WINDOW = 20  # the paper's mu_20


def pyplot() -> Any:
    """matplotlib.pyplot on the Agg back end."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def indexes_figure(
    real_actions: Sequence[float],
    n_s: Sequence[float],
    l_t: Sequence[float],
    title: str,
    mu: tuple[Sequence[float], Sequence[float]] | None = None,
) -> Any:
    """n_s and l_t per episode (dashed) and their mu_20 against real actions (Fig. 10).

    `mu`: the mu_20 of n_s and l_t at these points, for a sample of a longer run's
    episodes (`learning.training.LearningCurve`); computed from the values otherwise."""
    plt = pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    if mu is None:
        mu = (moving_average(n_s, WINDOW), moving_average(l_t, WINDOW))
    for ax, values, mean, label in ((axes[0], n_s, mu[0], "n_s"), (axes[1], l_t, mu[1], "l_t")):
        ax.plot(real_actions, values, "--", lw=0.8, label="per episode")
        ax.plot(real_actions, mean, "-", lw=1.8, label="mu_20")
        ax.set_ylabel(label)
        ax.legend()
    axes[1].set_xlabel("real actions")
    fig.suptitle(title)
    return fig


def q_figure(q: np.ndarray, title: str, n_cells: int) -> Any:
    """Q(s, a) as a grey map, actions down, tabular states across (Figs. 13-14)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(9, 3))
    image = ax.imshow(np.asarray(q), aspect="auto", cmap="gray", interpolation="nearest")
    ax.set_xlabel(f"state index (p * {1 << n_cells} + mask)")
    ax.set_ylabel("action (cell)")
    ax.set_title(title)
    fig.colorbar(image, ax=ax)
    return fig


def save_figure(fig: Any, path: Path, dpi: int = 120) -> Path:
    """Write a figure as PNG atomically and free it."""
    plt = pyplot()
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    write_atomic(Path(path), buf.getvalue())
    return Path(path)
