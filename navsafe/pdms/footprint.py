"""Ego footprint corners and centre from rear-axle states (NAVSIM ``state_array_to_coords_array``)."""

from __future__ import annotations

import numpy as np

from navsafe.pdms.config import DEFAULT_CONFIG, PDMSConfig
from navsafe.pdms.states import BoxPoint, State


def ego_coords(states: np.ndarray, config: PDMSConfig = DEFAULT_CONFIG) -> np.ndarray:
    """Footprint points of the Pacifica.

    NAVSIM's ``translate_lon_and_lat`` offsets a corner by ``lat cos(h + pi/2) + lon cos(h)`` (and the
    same with sin); the four trigonometric values are computed once and shared by all corners.

    Args:
        states: ``(N, T, len(State))`` rear-axle states, global frame.
    Returns:
        ``(N, T, len(BoxPoint), 2) float64``: FL, RL, RR, FR corners then the box centre, global frame.
    """
    headings = states[..., State.HEADING]
    cos, sin = np.cos(headings), np.sin(headings)
    h_lat = headings + np.pi / 2.0
    cos_lat, sin_lat = np.cos(h_lat), np.sin(h_lat)
    d = config.rear_axle_to_center_m
    cx = states[..., State.X] + d * cos
    cy = states[..., State.Y] + d * sin
    hl, hw = config.half_length_m, config.half_width_m
    out = np.empty(states.shape[:-1] + (len(BoxPoint), 2), dtype=np.float64)
    out[..., BoxPoint.CENTER, 0] = cx
    out[..., BoxPoint.CENTER, 1] = cy
    for point, lon, lat in ((BoxPoint.FRONT_LEFT, hl, hw), (BoxPoint.FRONT_RIGHT, hl, -hw),
                            (BoxPoint.REAR_LEFT, -hl, hw), (BoxPoint.REAR_RIGHT, -hl, -hw)):
        out[..., point, 0] = cx + (lat * cos_lat + lon * cos)
        out[..., point, 1] = cy + (lat * sin_lat + lon * sin)
    return out


def box_corners(centers: np.ndarray, headings: np.ndarray, lengths: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """``(..., 4, 2)`` corners FL, RL, RR, FR of oriented boxes (nuplan ``OrientedBox`` corner order)."""
    c, s = np.cos(headings), np.sin(headings)
    hl, hw = lengths / 2.0, widths / 2.0
    lon = np.stack([hl, -hl, -hl, hl], axis=-1)
    lat = np.stack([hw, hw, -hw, -hw], axis=-1)
    x = centers[..., 0, None] + lon * c[..., None] - lat * s[..., None]
    y = centers[..., 1, None] + lon * s[..., None] + lat * c[..., None]
    return np.stack([x, y], axis=-1)
