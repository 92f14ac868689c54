"""Figures for learning runs and experiments (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def save(fig, path: Path) -> Path:
    """Lay out, write (PNG, 120 dpi) and close a figure."""
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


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
    return save(fig, path)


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
    return save(fig, path)


def adaptation(summary: dict[str, Any], out: Path, time_label: str = "operation time [s]",
               cost_label: str = "operation trials") -> list[Path]:
    """Figs. 7-1/7-2 style: tracked vs true σ, χ² per state with bounds, cost over time with events."""
    import numpy as np

    s = dict(summary["series"])
    t = np.asarray(s["t"], dtype=float)
    gaps = np.flatnonzero(np.diff(t) > 1.0) + 1  # break the lines over variance trial / relearning
    for key in ("true_sigma", "sigma_pi", "sigma_hat", "lower", "upper", "chi2"):
        vals = list(s[key])
        for g in gaps[::-1]:
            vals.insert(g, None)
        s[key] = vals
    t = np.insert(t, gaps, np.nan)
    ev = summary["events"]
    marks = [(e["t"], e["event"]) for e in ev if e["event"] in ("trigger", "relearn_start", "relearn_end")]
    paths = []

    def mark(ax):
        for x, name in marks:
            ax.axvline(x, color={"trigger": "tab:red", "relearn_start": "tab:orange"}.get(name, "tab:green"),
                       ls="--", lw=1, label=name)

    fig, ax = plt.subplots(figsize=(7, 3.4))
    ax.plot(t, [np.nan if v is None else v for v in s["true_sigma"]], "k:", label="true σ")
    ax.plot(t, [np.nan if v is None else v for v in s["sigma_hat"]], "tab:green", label="tracked σ̂ (Eq. 7-5)")
    ax.plot(t, [np.nan if v is None else v for v in s["sigma_pi"]], "tab:blue", lw=1, label="σ_ε,π of the controller")
    mark(ax)
    ax.set_xlabel(time_label)
    ax.set_ylabel("standard deviation")
    ax.legend(frameon=False, fontsize=8)
    paths.append(save(fig, out / "sigma_tracking.png"))

    fig, ax = plt.subplots(figsize=(7, 3.4))
    chi = np.array([[np.nan] * len(next(c for c in s["chi2"] if c is not None)) if c is None else c for c in s["chi2"]])
    names = summary["settings"]["plant"]["state_names"]
    for i in range(chi.shape[1]):
        ax.plot(t, chi[:, i], lw=1, label=f"χ² {names[i]}")
    ax.plot(t, [np.nan if v is None else v for v in s["lower"]], "k:", lw=1)
    ax.plot(t, [np.nan if v is None else v for v in s["upper"]], "k:", lw=1, label="99 % bounds")
    mark(ax)
    ax.set_yscale("log")
    ax.set_xlabel(time_label)
    ax.legend(frameon=False, fontsize=7, ncol=3)
    paths.append(save(fig, out / "chi2.png"))

    fig, ax = plt.subplots(figsize=(7, 3.4))
    op = [r for r in summary["trials"] if "operate_time" in r]
    ax.plot([r["operate_time"] for r in op], [r["total_cost"] for r in op], "o-", ms=3, label=cost_label)
    mark(ax)
    ax.set_xlabel(time_label)
    ax.set_ylabel("total cost per trial")
    ax.legend(frameon=False, fontsize=8)
    paths.append(save(fig, out / "cost_over_time.png"))
    return paths
