"""Bird's-eye-view pictures of a scene, with the front camera beside it when loaded.

The view is the current ego frame rotated so that the ego drives up the page: page x = -y_ego
(left is left), page y = x_ego (forward is up), metres. Drawn: drivable layers (roadblocks,
roadblock connectors, intersections, car parks), lane outlines and baselines, crosswalks,
walkways, stop lines, lane connectors coloured by their traffic-light state, annotated boxes by
class (with velocity arrows), the ego footprint, its history, the human future, the route
centerline and a scale bar.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from navsafe.data.scene import Scene
from navsafe.errors import NavsafeError
from navsafe.geometry import global_to_ego
from navsafe.render.figures import figure_pixels, save_figure

CLASS_COLOURS: dict[str, str] = {
    "vehicle": "#1f77b4", "pedestrian": "#d62728", "bicycle": "#9467bd", "traffic_cone": "#ff7f0e",
    "barrier": "#8c564b", "czone_sign": "#e377c2", "generic_object": "#7f7f7f",
}
EGO_LENGTH_M, EGO_WIDTH_M, EGO_REAR_M = 5.176, 2.297, 1.127  # nuPlan Pacifica


def _page(xy_ego: np.ndarray) -> np.ndarray:
    """Ego-frame ``(..., 2)`` points to page coordinates (x = -y_ego, y = x_ego)."""
    xy_ego = np.asarray(xy_ego, dtype=np.float64)
    return np.stack([-xy_ego[..., 1], xy_ego[..., 0]], axis=-1)


def _geometry_rings(geom, origin: np.ndarray, holes: bool = False) -> list[np.ndarray]:
    """Exterior rings (or, with ``holes``, interior rings) in page coords of a (multi)polygon
    given in the global frame."""
    out = []
    for poly in getattr(geom, "geoms", [geom]):
        if poly.is_empty or poly.geom_type != "Polygon":
            continue
        rings = poly.interiors if holes else [poly.exterior]
        for ring in rings:
            xy = np.asarray(ring.coords)[:, :2]
            out.append(_page(global_to_ego(np.column_stack([xy, np.zeros(len(xy))]), origin)[:, :2]))
    return out


def _box_corners(x, y, length, width, yaw) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    dx = np.array([1, 1, -1, -1, 1]) * length / 2
    dy = np.array([1, -1, -1, 1, 1]) * width / 2
    return np.stack([x + c * dx - s * dy, y + s * dx + c * dy], axis=-1)


def render_scene(scene: Scene, out: str | Path, radius_m: float = 45.0, synthetic_note: str | None = None,
                 dpi: int = 110, trajectories: Mapping[str, tuple[np.ndarray, str]] | None = None,
                 title: str | None = None, legend: bool = True) -> Path:
    """Write a PNG of ``scene`` around the current ego pose; returns the path.

    ``trajectories``: extra trajectories to draw on the BEV panel, ``name -> (poses, colour)`` with
    ``poses: (K, 3) [x forward, y left, heading]`` in the current ego frame (rear axle), each from the
    ego's position and named in the legend. ``title``: the BEV panel's title instead of
    ``token · log · map``. ``legend=False`` leaves the legend out (thumbnails whose caption says
    what the colours are; it is a third of the drawing time)."""
    plt, fig = _scene_figure(scene, radius_m, synthetic_note, dpi, trajectories, title, legend)
    return save_figure(plt, fig, out, tight=False)


def scene_pixels(scene: Scene, radius_m: float = 45.0, synthetic_note: str | None = None, dpi: int = 110,
                 trajectories: Mapping[str, tuple[np.ndarray, str]] | None = None, title: str | None = None,
                 legend: bool = True) -> np.ndarray:
    """The picture :func:`render_scene` writes, as pixels ``(H, W, 3)`` uint8 RGB (for thumbnails:
    no PNG encoded and decoded on the way)."""
    plt, fig = _scene_figure(scene, radius_m, synthetic_note, dpi, trajectories, title, legend)
    return figure_pixels(plt, fig)


def _scene_figure(scene: Scene, radius_m: float, synthetic_note: str | None, dpi: int,
                  trajectories: Mapping[str, tuple[np.ndarray, str]] | None, title: str | None, legend: bool):
    """``(pyplot, figure)`` of :func:`render_scene`, laid out. The layout is fixed (the panels
    carry no tick labels, so margins for a title and the synthetic note are all they need):
    matplotlib's tight layout drew every figure once more only to measure it, a third of a
    thumbnail's time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon as MplPolygon

    frame = scene.current_frame
    origin = frame.ego_status.ego_pose.astype(np.float64)
    image = frame.cameras["CAM_F0"].image
    ncols = 2 if image is not None else 1
    fig, axes = plt.subplots(1, ncols, figsize=(7.5 * ncols, 7.5), dpi=dpi, squeeze=False)
    ax = axes[0, 0]
    ax.set_facecolor("#f4f4f0")
    if scene.map_api is not None:
        _draw_map(ax, scene, origin, radius_m, MplPolygon)
    _draw_agents(ax, frame, MplPolygon)
    _draw_ego(ax, scene, MplPolygon)
    for name, (poses, colour) in (trajectories or {}).items():
        _draw_trajectory(ax, name, poses, colour)
    lim = radius_m
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim * 0.6, lim * 1.4)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    _scale_bar(ax, lim)
    if title is None:
        title = f"{scene.token}  ·  {scene.metadata.log_name}  ·  {scene.metadata.map_name}"
    _panel_title(ax, title)
    if legend:
        ax.legend(loc="upper left", fontsize=7, framealpha=0.85)
    if image is not None:
        axes[0, 1].imshow(image)
        _panel_title(axes[0, 1], "CAM_F0")
        axes[0, 1].axis("off")
    if synthetic_note:
        fig.suptitle(synthetic_note, color="#b35900", fontsize=10, fontweight="bold", y=0.985)
    fig.subplots_adjust(left=0.01, right=0.99, bottom=0.01, top=0.915 if synthetic_note else 0.955, wspace=0.03)
    return plt, fig


def _panel_title(ax, text: str) -> None:
    """A title above the panel as plain text: ``set_title`` places itself clear of the tick labels
    on every draw, which these panels do not have (a sixth of a thumbnail's time)."""
    ax.text(0.5, 1.008, text, transform=ax.transAxes, ha="center", va="bottom", fontsize=9)


def _draw_map(ax, scene: Scene, origin: np.ndarray, radius_m: float, MplPolygon) -> None:
    from navsafe.data.map_api import MapLayer

    m = scene.map_api
    center = origin[:2]
    r = radius_m * 1.6
    layers = [MapLayer.ROADBLOCK, MapLayer.ROADBLOCK_CONNECTOR, MapLayer.INTERSECTION, MapLayer.CARPARK_AREA,
              MapLayer.LANE, MapLayer.LANE_CONNECTOR, MapLayer.CROSSWALK, MapLayer.WALKWAYS, MapLayer.STOP_LINE]
    ids = m.proximal_ids(center, r, layers)
    styles = {
        MapLayer.WALKWAYS: dict(facecolor="#dcdcd2", edgecolor="none", zorder=0),
        MapLayer.CARPARK_AREA: dict(facecolor="#cfd8dc", edgecolor="#90a4ae", zorder=1),
        MapLayer.ROADBLOCK: dict(facecolor="#d9d9d9", edgecolor="none", zorder=1),
        MapLayer.ROADBLOCK_CONNECTOR: dict(facecolor="#d9d9d9", edgecolor="none", zorder=1),
        MapLayer.INTERSECTION: dict(facecolor="#cccccc", edgecolor="#aaaaaa", zorder=1),
        MapLayer.LANE: dict(facecolor="none", edgecolor="#ffffff", linewidth=0.8, zorder=2),
        MapLayer.CROSSWALK: dict(facecolor="none", edgecolor="#555555", hatch="////", linewidth=0.5, zorder=3),
        MapLayer.STOP_LINE: dict(facecolor="#444444", edgecolor="none", alpha=0.6, zorder=3),
    }
    labels = {MapLayer.ROADBLOCK: "drivable", MapLayer.CROSSWALK: "crosswalk", MapLayer.CARPARK_AREA: "car park",
              MapLayer.WALKWAYS: "walkway"}
    for layer, style in styles.items():
        first = True
        for geom in m.polygons(layer, ids.get(layer, [])):
            for ring in _geometry_rings(geom, origin):
                label = labels.get(layer) if first else None
                ax.add_artist(MplPolygon(ring, closed=True, label=label, **style))
                first = False
            if style.get("facecolor", "none") != "none":
                for hole in _geometry_rings(geom, origin, holes=True):
                    ax.add_artist(MplPolygon(hole, closed=True, facecolor=ax.get_facecolor(), edgecolor="none",
                                            zorder=style.get("zorder", 1) + 0.1))
    for lane_id in ids.get(MapLayer.LANE, []):
        path = m.lane(lane_id).baseline_path
        xy = _page(global_to_ego(path, origin)[:, :2])
        ax.plot(xy[:, 0], xy[:, 1], color="#9e9e9e", lw=0.6, ls=(0, (4, 4)), zorder=2)
    light_state = dict(scene.current_frame.traffic_lights)
    labelled = set()
    for conn_id in ids.get(MapLayer.LANE_CONNECTOR, []):
        conn = m.lane_connector(conn_id)
        xy = _page(global_to_ego(conn.baseline_path, origin)[:, :2])
        state = light_state.get(int(conn_id)) if conn_id.isdigit() else None
        if state is None:
            ax.plot(xy[:, 0], xy[:, 1], color="#bdbdbd", lw=0.6, ls=(0, (2, 3)), zorder=2)
            continue
        colour, name = ("#e53935", "red light") if state else ("#43a047", "green light")
        ax.plot(xy[:, 0], xy[:, 1], color=colour, lw=1.6, zorder=3, label=None if name in labelled else name)
        labelled.add(name)
    route = list(scene.current_frame.roadblock_ids)
    if route:
        try:
            lane_ids = m.route_lane_ids(route)
        except KeyError:
            lane_ids = []
        first = True
        for lane_id in lane_ids:
            xy = _page(global_to_ego(m.lane_edge(lane_id).baseline_path, origin)[:, :2])
            ax.plot(xy[:, 0], xy[:, 1], color="#26a69a", lw=2.2, alpha=0.35, zorder=2,
                    label="route lanes" if first else None)
            first = False


def _draw_agents(ax, frame, MplPolygon) -> None:
    anns = frame.annotations
    if anns is None or len(anns) == 0:
        return
    seen = set()
    for box, name, vel in zip(anns.boxes, anns.names, anns.velocity_3d):
        corners = _page(_box_corners(box[0], box[1], box[3], box[4], box[6]))
        colour = CLASS_COLOURS.get(name, "#7f7f7f")
        ax.add_artist(MplPolygon(corners[:4], closed=True, facecolor=colour, edgecolor="black", lw=0.5, alpha=0.85,
                                zorder=5, label=None if name in seen else name))
        seen.add(name)
        front = _page(np.array([box[0] + np.cos(box[6]) * box[3] / 2, box[1] + np.sin(box[6]) * box[3] / 2]))
        centre = _page(box[:2])
        ax.plot([centre[0], front[0]], [centre[1], front[1]], color="black", lw=0.6, zorder=6)
        speed = float(np.hypot(vel[0], vel[1]))
        if speed > 0.2:
            v = _page(vel[:2])
            ax.arrow(centre[0], centre[1], v[0], v[1], width=0.12, color=colour, zorder=6, length_includes_head=True)


def _draw_ego(ax, scene: Scene, MplPolygon) -> None:
    cx = EGO_LENGTH_M / 2 - EGO_REAR_M
    corners = _page(_box_corners(cx, 0.0, EGO_LENGTH_M, EGO_WIDTH_M, 0.0))
    ax.add_artist(MplPolygon(corners[:4], closed=True, facecolor="#ffb300", edgecolor="black", lw=0.8, zorder=7,
                            label="ego"))
    history = _page(scene.get_history_trajectory().poses[:, :2])
    ax.plot(history[:, 0], history[:, 1], "o-", color="#6d4c41", ms=3, lw=1.2, zorder=8, label="ego history")
    n_future = len(scene.frames) - scene.metadata.num_history_frames
    if n_future > 0:
        future = scene.get_future_trajectory(n_future).poses[:, :2]
        fut = _page(np.vstack([[0.0, 0.0], future]))
        ax.plot(fut[:, 0], fut[:, 1], "o-", color="#e65100", ms=3, lw=1.5, zorder=8, label="human future")


def _draw_trajectory(ax, name: str, poses: np.ndarray, colour: str) -> None:
    """``poses: (K, 3)`` ego frame, drawn from the ego's position (the origin) with a legend entry."""
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] < 2:
        raise NavsafeError(f"render_scene: trajectory {name!r}: expected (K, 3) poses, got shape {poses.shape}")
    xy = _page(np.vstack([[0.0, 0.0], poses[:, :2]]))
    ax.plot(xy[:, 0], xy[:, 1], "o-", color=colour, ms=3.5, lw=2.0, zorder=9, label=name)


def _scale_bar(ax, lim: float) -> None:
    length = 10.0 if lim > 25 else 5.0
    x0, y0 = lim * 0.55, -lim * 0.52
    ax.plot([x0, x0 + length], [y0, y0], color="black", lw=3, zorder=9)
    ax.text(x0 + length / 2, y0 + lim * 0.025, f"{length:.0f} m", ha="center", va="bottom", fontsize=8, zorder=9)
