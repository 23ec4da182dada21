"""Training plots as PNG: reward curve and outcome counts per 100 episodes (the paper's figures)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ugv_stack.stats import trailing_sum

OUTCOME_COLOURS = {
    "success": "tab:green",
    "collision": "tab:red",
    "crop_contact": "tab:brown",
    "person_contact": "tab:purple",
    "timeout": "tab:gray",
}


def plot_training(rows: list[dict], out_dir: str | Path, title: str = "") -> list[Path]:
    """Write ``reward.png`` and ``outcomes.png`` from metrics rows; returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    if not rows:
        return []
    ep = np.array([int(r["episode"]) for r in rows])
    rew = np.array([float(r["reward"]) for r in rows])
    trail = trailing_sum(rew, 100) / np.minimum(np.arange(1, len(rew) + 1), 100)
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(ep, rew, lw=0.5, alpha=0.4, label="episode reward")
    ax.plot(ep, trail, lw=2, label="trailing 100 mean")
    ax.set_xlabel("episode")
    ax.set_ylabel("reward")
    ax.set_title(f"Reward {title}")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    p1 = out_dir / "reward.png"
    fig.savefig(p1, dpi=110)
    plt.close(fig)

    bins = (ep - 1) // 100
    nb = int(bins.max()) + 1
    fig, ax = plt.subplots(figsize=(8, 4))
    bottom = np.zeros(nb)
    for outcome, colour in OUTCOME_COLOURS.items():
        counts = np.bincount(bins[[r["outcome"] == outcome for r in rows]], minlength=nb)
        ax.bar(
            np.arange(nb) * 100 + 50, counts, width=90, bottom=bottom, color=colour, label=outcome
        )
        bottom += counts
    ax.set_xlabel("episode")
    ax.set_ylabel("outcomes per 100 episodes")
    ax.set_title(f"Outcomes {title}")
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    p2 = out_dir / "outcomes.png"
    fig.savefig(p2, dpi=110)
    plt.close(fig)
    return [p1, p2]
