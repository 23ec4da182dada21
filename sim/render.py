"""Top-down pictures of a field and an episode (matplotlib, Agg backend; field frame in metres).

Drawn: the fence, plants (green discs at their radius), stones (grey), people's walking paths
(dashed) and tracks, the robot's trajectory (start and end marked), the global path, the goal
and optional event markers such as contacts. ``episode_gif`` animates an episode.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ugv_stack.field import FieldMap


def _figure(
    field: FieldMap,
    trajectory: np.ndarray | None = None,
    people_tracks: Sequence[np.ndarray] | np.ndarray | None = None,
    goal: tuple[float, float] | None = None,
    global_path: np.ndarray | None = None,
    events: Sequence[tuple[float, float, str]] | None = None,
    title: str = "",
    people: np.ndarray | None = None,
    dpi: int = 100,
    markers: dict[str, np.ndarray] | None = None,
    goals: Sequence[tuple[float, float, str]] | None = None,
):
    from matplotlib.figure import Figure  # no pyplot: no GUI backend, thread-safe
    from matplotlib.patches import Circle, Rectangle

    w, h = field.width, field.height
    scale = 7.0 / max(w, h)
    fig = Figure(figsize=(max(w * scale, 3.0) + 0.6, max(h * scale, 3.0) + 0.6), dpi=dpi)
    ax = fig.add_subplot(1, 1, 1)
    ax.add_patch(Rectangle((0, 0), w, h, fill=False, lw=2.5, ec="saddlebrown"))
    for (x, y), r in zip(field.plants, field.plant_radii, strict=True):
        ax.add_patch(Circle((x, y), r, color="forestgreen", lw=0))
    for s in field.stones:
        ax.add_patch(Circle(s.center, s.radius, color="dimgray", lw=0))
    for p in field.people:
        poly = p.polyline()
        ax.plot(poly[:, 0], poly[:, 1], ls="--", lw=0.8, color="orange", alpha=0.7)
    if people_tracks is not None:
        if isinstance(people_tracks, np.ndarray) and people_tracks.ndim == 3:
            tracks = [people_tracks[:, k] for k in range(people_tracks.shape[1])]
        else:
            tracks = [np.asarray(t) for t in people_tracks]
        for t in tracks:
            if len(t):
                ax.plot(t[:, 0], t[:, 1], lw=1.2, color="darkorange", alpha=0.9)
    if people is not None:
        for x, y in np.asarray(people).reshape(-1, 2):
            ax.add_patch(Circle((x, y), 0.25, color="darkorange", alpha=0.8, lw=0))
    if global_path is not None and len(global_path):
        gp = np.asarray(global_path)
        ax.plot(gp[:, 0], gp[:, 1], lw=1.0, color="royalblue", alpha=0.6, ls=":")
    if trajectory is not None and len(trajectory):
        tr = np.asarray(trajectory)
        ax.plot(tr[:, 0], tr[:, 1], lw=1.8, color="crimson")
        ax.plot(tr[0, 0], tr[0, 1], "o", color="crimson", ms=6)
        ax.plot(tr[-1, 0], tr[-1, 1], "s", color="crimson", ms=6)
    if goal is not None:
        ax.plot(goal[0], goal[1], "*", color="gold", mec="black", ms=14)
        ax.add_patch(Circle(goal, 0.20, fill=False, ec="black", lw=0.8, ls="--"))
    for x, y, label in events or []:
        ax.plot(x, y, "X", color="black", ms=9)
        ax.annotate(label, (x, y), textcoords="offset points", xytext=(5, 5), fontsize=8)
    for x, y, label in goals or []:
        ax.plot(x, y, "*", color="gold", mec="black", ms=13)
        ax.annotate(label, (x, y), textcoords="offset points", xytext=(6, 4), fontsize=7)
    if markers:
        palette = ["tab:red", "tab:blue", "tab:purple", "tab:cyan", "tab:olive", "tab:pink", "k"]
        for k, (label, pts) in enumerate(sorted(markers.items())):
            pts = np.asarray(pts, dtype=float).reshape(-1, 2)
            if len(pts):
                ax.scatter(
                    pts[:, 0],
                    pts[:, 1],
                    s=14,
                    marker="x",
                    lw=1.0,
                    color=palette[k % len(palette)],
                    label=f"{label} ({len(pts)})",
                    zorder=5,
                )
        ax.legend(
            fontsize=7, loc="upper right", framealpha=0.8, title="interventions", title_fontsize=7
        )
    ax.set_xlim(-0.3, w + 0.3)
    ax.set_ylim(-0.3, h + 0.3)
    ax.set_aspect("equal")
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.set_title(title or field.name, fontsize=10)
    fig.tight_layout()
    return fig


def top_down_png(
    path_png: str | Path,
    field: FieldMap,
    trajectory: np.ndarray | None = None,
    people_tracks: Sequence[np.ndarray] | np.ndarray | None = None,
    goal: tuple[float, float] | None = None,
    global_path: np.ndarray | None = None,
    events: Sequence[tuple[float, float, str]] | None = None,
    title: str = "",
    markers: dict[str, np.ndarray] | None = None,
    goals: Sequence[tuple[float, float, str]] | None = None,
) -> Path:
    """Write a top-down PNG; ``trajectory`` (n, >=2) [m], ``people_tracks`` one (n, 2) per
    person (or an (n, k, 2) array), ``events`` (x, y, label) markers. Returns the path."""
    out = Path(path_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig = _figure(
        field,
        trajectory,
        people_tracks,
        goal,
        global_path,
        events,
        title,
        markers=markers,
        goals=goals,
    )
    fig.savefig(out)
    return out


def top_down_rgb(
    field: FieldMap,
    trajectory: np.ndarray | None = None,
    people: np.ndarray | None = None,
    goal: tuple[float, float] | None = None,
    global_path: np.ndarray | None = None,
    title: str = "",
    dpi: int = 60,
) -> np.ndarray:
    """The same picture as an (H, W, 3) uint8 array (Gymnasium ``rgb_array`` rendering)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = _figure(field, trajectory, None, goal, global_path, None, title, people, dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def episode_gif(
    path_gif: str | Path,
    field: FieldMap,
    trajectory: np.ndarray,
    people_tracks: np.ndarray | None = None,
    goal: tuple[float, float] | None = None,
    global_path: np.ndarray | None = None,
    every: int = 5,
    fps: int = 10,
) -> Path:
    """Animated GIF of an episode: one frame every ``every`` steps (robot, people, trail).

    ``people_tracks`` is (n, k, 2) aligned with ``trajectory`` (n, >=2).
    """
    from PIL import Image

    tr = np.asarray(trajectory)
    frames = []
    for i in list(range(0, len(tr), every)) + [len(tr) - 1]:
        people = None if people_tracks is None else np.asarray(people_tracks)[i]
        rgb = top_down_rgb(field, tr[: i + 1], people, goal, global_path, f"t = {i * 0.1:.1f} s")
        frames.append(Image.fromarray(rgb).convert("P", palette=Image.ADAPTIVE))
    out = Path(path_gif)
    out.parent.mkdir(parents=True, exist_ok=True)
    frames[0].save(out, save_all=True, append_images=frames[1:], duration=int(1000 / fps), loop=0)
    return out
