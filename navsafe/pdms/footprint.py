"""Ego footprint corners and centre from rear-axle states (NAVSIM ``state_array_to_coords_array``)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from navsafe.pdms.config import DEFAULT_CONFIG, PDMSConfig
from navsafe.pdms.states import BoxPoint, State

#: Rows of :attr:`Footprint.boxes` (the first rows of a ``navsafe.pdms.box_hits`` parallelogram table).
BOX_ROWS = 9
CENTER_X, CENTER_Y, LON_X, LON_Y, LAT_X, LAT_Y = range(6)


class Footprint(NamedTuple):
    """Ego footprints and the pieces they are made of.

    Attributes:
        coords: ``(N, T, len(BoxPoint), 2)`` FL, RL, RR, FR corners then the box centre, global frame
            (a view of a point-major ``(2, len(BoxPoint), N, T)`` array: ``coords[..., p, 0]`` is contiguous).
        cos, sin: ``(N, T)`` ``cos(h)``, ``sin(h)`` of the rear-axle headings (NAVSIM's values, shared with TTC).
        boxes: ``(9, N, T)``; rows ``CENTER_X, CENTER_Y`` the box centre, ``LON_X, LON_Y`` the half-length
            edge ``hl (cos h, sin h)``, ``LAT_X, LAT_Y`` the half-width edge ``hw (cos(h + pi/2), sin(h + pi/2))``;
            rows 6-8 are left unset for :func:`navsafe.pdms.box_hits.rectangle_table` (same row layout).
    """

    coords: np.ndarray
    cos: np.ndarray
    sin: np.ndarray
    boxes: np.ndarray


def ego_footprint(states: np.ndarray, config: PDMSConfig = DEFAULT_CONFIG,
                  heading_trig: tuple[np.ndarray, np.ndarray] | None = None) -> Footprint:
    """Footprint points of the Pacifica (:func:`ego_coords`) with their centre, edge vectors and trigonometry.

    NAVSIM's ``translate_lon_and_lat`` offsets a corner by ``lat cos(h + pi/2) + lon cos(h)`` (and the
    same with sin); the four trigonometric values are computed once and shared by all corners. With
    ``a = hw cos(h + pi/2)`` and ``b = hl cos(h)`` the four offsets are ``a + b``, ``b - a``, ``a - b``
    and ``-a - b``: negation is exact in floating point, so two sums give all four, bit for bit.

    Args:
        states: ``(N, T, len(State))`` rear-axle states, global frame.
        heading_trig: optional ``(cos, sin)`` of the headings, each ``(N, T)`` (from
            :func:`~navsafe.pdms.simulation.simulate_with_trig`; computed when absent).
    """
    if heading_trig is None:
        headings = states[..., State.HEADING]
        cos, sin = np.cos(headings), np.sin(headings)
    else:
        cos, sin = heading_trig
    # NAVSIM takes cos / sin of h + pi/2; -sin h and cos h are the same up to the rounding of that sum
    # (< 3e-16 m at the corners) and need no further transcendental pass
    cos_lat, sin_lat = -sin, cos
    d = config.rear_axle_to_center_m
    hl, hw = config.half_length_m, config.half_width_m
    shape = states.shape[:-1]
    points = np.empty((2, len(BoxPoint)) + shape, dtype=np.float64)  # (axis, point, N, T)
    boxes = np.empty((BOX_ROWS,) + shape, dtype=np.float64)
    for axis, pos, trig, trig_lat in ((0, State.X, cos, cos_lat), (1, State.Y, sin, sin_lat)):
        out = points[axis]
        center = np.multiply(trig, d, out=boxes[CENTER_X + axis])
        center += states[..., pos]  # x + d cos(h), as NAVSIM
        out[BoxPoint.CENTER] = center
        lat = np.multiply(trig_lat, hw, out=boxes[LAT_X + axis])
        lon = np.multiply(trig, hl, out=boxes[LON_X + axis])
        front_left = lat + lon  # (lat = +hw, lon = +hl)
        front_right = lon - lat  # (-hw, +hl): -a + b == b - a
        np.add(center, front_left, out=out[BoxPoint.FRONT_LEFT])
        np.add(center, front_right, out=out[BoxPoint.FRONT_RIGHT])
        np.subtract(center, front_right, out=out[BoxPoint.REAR_LEFT])  # (+hw, -hl): a - b == -(b - a)
        np.subtract(center, front_left, out=out[BoxPoint.REAR_RIGHT])  # (-hw, -hl): -a - b == -(a + b)
    coords = points.transpose(tuple(range(2, 2 + len(shape))) + (1, 0))
    return Footprint(coords, cos, sin, boxes)


def ego_coords(states: np.ndarray, config: PDMSConfig = DEFAULT_CONFIG) -> np.ndarray:
    """Footprint points of the Pacifica (NAVSIM ``state_array_to_coords_array``).

    Args:
        states: ``(N, T, len(State))`` rear-axle states, global frame.
    Returns:
        ``(N, T, len(BoxPoint), 2) float64``: FL, RL, RR, FR corners then the box centre, global frame.
    """
    return ego_footprint(states, config).coords


def box_corners(centers: np.ndarray, headings: np.ndarray, lengths: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """``(..., 4, 2)`` corners FL, RL, RR, FR of oriented boxes (nuplan ``OrientedBox`` corner order)."""
    c, s = np.cos(headings), np.sin(headings)
    hl, hw = lengths / 2.0, widths / 2.0
    lon = np.stack([hl, -hl, -hl, hl], axis=-1)
    lat = np.stack([hw, hw, -hw, -hw], axis=-1)
    x = centers[..., 0, None] + lon * c[..., None] - lat * s[..., None]
    y = centers[..., 1, None] + lon * s[..., None] + lat * c[..., None]
    return np.stack([x, y], axis=-1)
