"""Pictures of vocabularies and scores (matplotlib, Agg; nothing opens a window)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from navsafe.render.figures import save_figure


def _figure(width_in: float, height_in: float):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt, plt.figure(figsize=(width_in, height_in), dpi=120)


def draw_vocabulary(vocab, out: str | Path, max_lines: int = 8192, values: np.ndarray | None = None,
                    title: str | None = None) -> Path:
    """The vocabulary's trajectories in the ego frame (x forward = up, y left = left), thin lines;
    with ``values`` ``(K,)`` coloured by them (viridis) instead of by lateral end point."""
    from matplotlib.collections import LineCollection

    poses = np.asarray(vocab.poses, dtype=np.float64)
    k = len(poses)
    idx = np.arange(k) if k <= max_lines else np.random.default_rng(0).choice(k, max_lines, replace=False)
    xy = np.concatenate([np.zeros((len(idx), 1, 2)), poses[idx, :, :2]], axis=1)
    segs = np.stack([-xy[..., 1], xy[..., 0]], axis=-1)  # plot (-y, x): left of the ego is left
    plt, fig = _figure(6.0, 7.0)
    ax = fig.add_subplot(1, 1, 1)
    colour = values[idx] if values is not None else poses[idx, -1, 1]
    lc = LineCollection(segs, linewidths=0.4, alpha=0.35 if len(idx) > 1000 else 0.7, cmap="viridis"
                        if values is not None else "coolwarm")
    lc.set_array(np.asarray(colour, dtype=np.float64))
    ax.add_collection(lc)
    ax.autoscale()
    ax.set_aspect("equal")
    ax.plot([0], [0], marker="^", color="black", markersize=8)
    ax.set_xlabel("lateral [m] (left <- -> right)")
    ax.set_ylabel("forward x [m]")
    fig.colorbar(lc, ax=ax, shrink=0.7, label="value" if values is not None else "lateral end point y [m] (left +)")
    ax.set_title(title or f"{vocab.name}: {k} trajectories, {vocab.num_poses} poses at {vocab.interval_s:g} s"
                 + (f" ({len(idx)} drawn)" if len(idx) < k else ""), fontsize=9)
    return save_figure(plt, fig, out)
