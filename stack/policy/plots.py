"""Figures of a training run: the reward curve per epoch (the paper's Figure 2)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure


def plot_reward_curve(rows: Sequence[Mapping[str, object]], path: Path, title: str = "PPO training") -> Path:
    """Mean episode return per epoch with a one-std band, and the success rate; written as PNG.

    Args:
        rows: per-epoch log rows with ``epoch``, ``return_mean``, ``return_std`` and
            ``success_rate`` (NaN where no episode ended in the epoch).
        path: PNG file to write.
        title: figure title.

    Returns:
        ``path``.
    """
    epochs = [int(log_number(row["epoch"])) for row in rows]
    mean = [log_number(row["return_mean"]) for row in rows]
    std = [log_number(row["return_std"]) for row in rows]
    low = [m - s for m, s in zip(mean, std, strict=True)]
    high = [m + s for m, s in zip(mean, std, strict=True)]
    success = [log_number(row["success_rate"]) for row in rows]

    figure = Figure(figsize=(7.0, 4.0), dpi=120)
    FigureCanvasAgg(figure)
    axes = figure.add_subplot(1, 1, 1)
    axes.fill_between(epochs, low, high, color="tab:blue", alpha=0.15, linewidth=0, label="mean ± std")
    axes.plot(epochs, mean, color="tab:blue", marker="o", markersize=3, label="mean episode return")
    axes.set_xlabel("epoch")
    axes.set_ylabel("episode return")
    axes.grid(alpha=0.3)
    rate = axes.twinx()
    rate.plot(epochs, success, color="tab:green", linestyle="--", label="success rate")
    rate.set_ylim(-0.02, 1.02)
    rate.set_ylabel("success rate")
    lines = axes.get_legend_handles_labels()
    more = rate.get_legend_handles_labels()
    axes.legend(lines[0] + more[0], lines[1] + more[1], loc="upper left", fontsize=8)
    axes.set_title(title)
    figure.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path)
    return path


def log_number(value: object) -> float:
    """A log cell (``progress.csv``, a JSON log) as float; empty or missing cells become NaN."""
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return math.nan
    return number
