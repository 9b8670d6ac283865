"""Bird's-eye picture of a scored scene: map polygons, track boxes, reference and simulated rollouts."""

from __future__ import annotations

import textwrap
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from navsafe.pdms.api import ScoringContext
from navsafe.pdms.footprint import ego_coords
from navsafe.pdms.states import BoxPoint, MapLayer, State

_LAYER_STYLE = {
    MapLayer.ROADBLOCK: {"facecolor": "#e6e6e6", "edgecolor": "#b0b0b0", "lw": 0.8, "zorder": 0},
    MapLayer.INTERSECTION: {"facecolor": "#d9e3f0", "edgecolor": "#8aa1c1", "lw": 0.8, "zorder": 0},
    MapLayer.CARPARK_AREA: {"facecolor": "#e8f0d9", "edgecolor": "#9fb57a", "lw": 0.8, "zorder": 0},
    MapLayer.LANE: {"facecolor": "none", "edgecolor": "#9a9a9a", "lw": 0.5, "ls": "--", "zorder": 1},
    MapLayer.LANE_CONNECTOR: {"facecolor": "none", "edgecolor": "#9a9a9a", "lw": 0.5, "ls": ":", "zorder": 1},
}
_TRACK_COLOR = {"vehicle": "#3b6fb6", "pedestrian": "#c0392b", "bicycle": "#8e44ad"}


def plot_scene(
    context: ScoringContext,
    interpolated: np.ndarray,
    simulated: np.ndarray,
    labels: Sequence[str],
    title: str = "",
    path: str | Path | None = None,
    margin_m: float = 15.0,
    track_steps: Sequence[int] = (0, 20, 40),
):
    """Draw the scene; save to ``path`` (PNG) if given. Returns the matplotlib figure.

    Args:
        interpolated: ``(N, T, len(State))`` reference states each rollout tracked (dotted).
        simulated: ``(N, T, len(State))`` simulated rollouts (solid, footprints at t = 0 and at the end).
        labels: one legend label per rollout.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon as PolygonPatch

    fig, ax = plt.subplots(figsize=(9, 7), dpi=120)
    mp = context.map_context
    for poly, layer in zip(mp.polygons, mp.polygon_types, strict=True):
        style = _LAYER_STYLE.get(layer, _LAYER_STYLE[MapLayer.ROADBLOCK])
        ax.add_patch(PolygonPatch(np.asarray(poly.exterior.coords), closed=True, **style))
    line = mp.centerline
    ax.plot(line[:, 0], line[:, 1], color="#7f8c8d", lw=0.8, ls="-.", label="route centerline", zorder=2)

    obs = context.observation
    for j, kind in enumerate(obs.track_types):
        color = _TRACK_COLOR.get(kind, "#d35400")
        for k, step in enumerate(track_steps):
            if step < obs.num_steps and obs.present[step, j]:
                alpha = 0.85 if k == 0 else 0.25
                ax.add_patch(PolygonPatch(obs.corners[step, j], closed=True, facecolor=color, alpha=alpha,
                                          edgecolor="k", lw=0.4, zorder=3))
        first = np.flatnonzero(obs.present[:, j])
        if len(first):
            cx, cy = obs.centroids[first[0], j]
            ax.annotate(obs.track_ids[j], (cx, cy), fontsize=7, ha="center", va="center", zorder=6)

    colors = ["#27ae60", "#e67e22", "#2c3e50", "#16a085"]
    coords = ego_coords(simulated)
    for i, label in enumerate(labels):
        color = colors[i % len(colors)]
        ax.plot(interpolated[i, :, State.X], interpolated[i, :, State.Y], ls=":", lw=1.2, color=color, zorder=4)
        ax.plot(simulated[i, :, State.X], simulated[i, :, State.Y], lw=1.8, color=color, label=label, zorder=5)
        ax.add_patch(PolygonPatch(coords[i, -1, : BoxPoint.CENTER], closed=True, facecolor="none",
                                  edgecolor=color, lw=1.4, zorder=5))
    if len(labels):
        ax.add_patch(PolygonPatch(coords[0, 0, : BoxPoint.CENTER], closed=True, facecolor="none", edgecolor="k",
                                  lw=1.2, ls="--", zorder=5, label="ego at t = 0"))
    pts = np.concatenate([simulated[..., :2].reshape(-1, 2), interpolated[..., :2].reshape(-1, 2)])
    lo, hi = pts.min(axis=0) - margin_m, pts.max(axis=0) + margin_m
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (global)")
    ax.set_ylabel("y [m] (global)")
    ax.set_title("\n".join(textwrap.wrap(title, 110)) if "\n" not in title else title, fontsize=8)
    ax.plot([], [], ls=":", color="k", label="interpolated reference (tracked)")
    steps_s = ", ".join(f"{s * 0.1:g} s" for s in track_steps)
    ax.add_patch(PolygonPatch(np.zeros((3, 2)), closed=True, facecolor="#3b6fb6", alpha=0.5,
                              label=f"tracks at {steps_s} (fading)"))
    ax.legend(loc="best", fontsize=7)
    fig.tight_layout()
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path)
    return fig


def plot_parity_case(case_path: str | Path, path: str | Path | None = None):
    """Score a parity case and draw it (reference and proposal, with our subscores in the title)."""
    from navsafe.pdms.interpolation import interpolate_trajectories
    from navsafe.pdms.parity import load_case
    from navsafe.pdms.scorer import aggregate, score_states
    from navsafe.pdms.simulation import simulate

    case = load_case(case_path)
    ctx = case.context
    prop = interpolate_trajectories(case.proposal_poses[None], ctx.initial_state, case.proposal_interval_s)
    interpolated = np.concatenate([ctx.reference_states[None], prop])
    simulated = simulate(interpolated, ctx.initial_state)
    agg = aggregate(score_states(simulated, ctx.observation, ctx.map_context))
    exp = case.expected
    title = (f"{case.case_id}: " + "\n".join(textwrap.wrap(case.description, 100)) + "\n"
             f"ours NC {agg['no_at_fault_collisions'][0]:g} DAC {agg['drivable_area_compliance'][0]:g} "
             f"TTC {agg['time_to_collision_within_bound'][0]:g} C {agg['comfort'][0]:g} "
             f"EP {agg['ego_progress'][0]:.4f} PDMS {agg['score'][0]:.4f} | NAVSIM PDMS {exp['PDMS']:.4f}")
    return plot_scene(ctx, interpolated, simulated, ["reference (PDM-Closed stand-in)", "proposal"], title, path)
