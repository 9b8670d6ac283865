"""Ego footprint corners and centre from rear-axle states (NAVSIM ``state_array_to_coords_array``)."""

from __future__ import annotations

import numpy as np
import shapely

from navsafe.pdms.config import DEFAULT_CONFIG, PDMSConfig
from navsafe.pdms.states import BoxPoint, State


def _translate(centers: np.ndarray, headings: np.ndarray, lon_m: float, lat_m: float) -> np.ndarray:
    """NAVSIM's ``translate_lon_and_lat`` (same arithmetic: ``lat cos(h + pi/2) + lon cos(h)``)."""
    half_pi = np.pi / 2.0
    h_lat = headings + half_pi
    return centers + np.stack(
        [lat_m * np.cos(h_lat) + lon_m * np.cos(headings), lat_m * np.sin(h_lat) + lon_m * np.sin(headings)],
        axis=-1,
    )


def ego_coords(states: np.ndarray, config: PDMSConfig = DEFAULT_CONFIG) -> np.ndarray:
    """Footprint points of the Pacifica.

    Args:
        states: ``(N, T, len(State))`` rear-axle states, global frame.
    Returns:
        ``(N, T, len(BoxPoint), 2) float64``: FL, RL, RR, FR corners then the box centre, global frame.
    """
    headings = states[..., State.HEADING]
    cos, sin = np.cos(headings), np.sin(headings)
    d = config.rear_axle_to_center_m
    centers = states[..., State.X : State.Y + 1] + np.stack([d * cos, d * sin], axis=-1)
    hl, hw = config.half_length_m, config.half_width_m
    out = np.empty(states.shape[:-1] + (len(BoxPoint), 2), dtype=np.float64)
    out[..., BoxPoint.CENTER, :] = centers
    out[..., BoxPoint.FRONT_LEFT, :] = _translate(centers, headings, hl, hw)
    out[..., BoxPoint.FRONT_RIGHT, :] = _translate(centers, headings, hl, -hw)
    out[..., BoxPoint.REAR_LEFT, :] = _translate(centers, headings, -hl, hw)
    out[..., BoxPoint.REAR_RIGHT, :] = _translate(centers, headings, -hl, -hw)
    return out


def polygon_rings(coords: np.ndarray) -> np.ndarray:
    """``(..., 5, 2)`` closed rings FL, RL, RR, FR, FL from footprint points (CENTER replaced by FL)."""
    rings = coords.copy()
    rings[..., BoxPoint.CENTER, :] = rings[..., BoxPoint.FRONT_LEFT, :]
    return rings


def polygons(rings: np.ndarray) -> np.ndarray:
    """shapely polygons from ``(..., 5, 2)`` rings (object array of the leading shape)."""
    return shapely.polygons(rings)


def box_corners(centers: np.ndarray, headings: np.ndarray, lengths: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """``(..., 4, 2)`` corners FL, RL, RR, FR of oriented boxes (nuplan ``OrientedBox`` corner order)."""
    c, s = np.cos(headings), np.sin(headings)
    hl, hw = lengths / 2.0, widths / 2.0
    lon = np.stack([hl, -hl, -hl, hl], axis=-1)
    lat = np.stack([hw, hw, -hw, -hw], axis=-1)
    x = centers[..., 0, None] + lon * c[..., None] - lat * s[..., None]
    y = centers[..., 1, None] + lon * s[..., None] + lat * c[..., None]
    return np.stack([x, y], axis=-1)
