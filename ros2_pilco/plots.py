"""Figures for learning runs and experiments (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def learning_curve(trials: Sequence[dict[str, Any]], path: Path, title: str = "") -> Path:
    """Total cost per trial as bars (random trials grey, solved trials green), like Fig. 4-2 (top)."""
    fig, ax = plt.subplots(figsize=(7, 3.6))
    idx = [t["trial"] for t in trials]
    cost = [t["total_cost"] for t in trials]
    colours = ["0.6" if t["kind"] != "policy" else ("tab:green" if t["solved"] else "tab:blue") for t in trials]
    ax.bar(idx, cost, color=colours)
    pred = [(t["trial"], t["predicted_cost"]) for t in trials if t.get("predicted_cost") is not None]
    if pred:
        ax.plot(*zip(*pred), "k.--", lw=1, label="predicted (model)")
        ax.legend(loc="upper right", frameon=False)
    ax.set_xlabel("trial")
    ax.set_ylabel("total cost")
    ax.set_title(title or "PILCO learning curve (grey: random, green: solved)")
    ax.set_xticks(idx)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def trajectory(times, states, actions, state_names: Sequence[str], path: Path, title: str = "") -> Path:
    """States and control of one trial (Figs. 4-3/4-4 middle and bottom)."""
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for i, name in enumerate(state_names):
        a1.plot(times, states[:, i], label=name)
    a1.legend(ncol=len(state_names), frameon=False, fontsize=8)
    a1.set_ylabel("state")
    a2.step(times[:-1], actions[:, 0], where="post")
    a2.set_ylabel("u")
    a2.set_xlabel("time [s]")
    a1.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
