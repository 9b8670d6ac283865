"""C: comfort (NAVSIM ``scoring/pdm_comfort_metrics.py``), six checks on the 41 simulated states.

All filters are ``scipy.signal.savgol_filter`` (mode 'interp') with NAVSIM's arguments, values rounded
to 8 decimals, bounds strict, every step:

1. longitudinal acceleration ``ax``: window 41, poly 2, in (-4.05, 2.40);
2. lateral acceleration ``ay``: window 41, poly 2, ``|.| < 4.89``;
3. jerk magnitude: ``hypot(ax, ay)`` pre-smoothed with window **8** (even: SciPy evaluates at the
   half-sample position), rounded, then derivative window 41, poly 2, ``|.| < 8.37``;
4. longitudinal jerk: ``ax`` the same way, ``|.| < 4.13``;
5. yaw acceleration: phase-unwrapped heading, window **5** (NAVSIM does not pass its window down),
   poly 3, second derivative, ``|.| < 1.93``;
6. yaw rate: unwrapped heading, window 5, poly 2, first derivative, ``|.| < 0.95``.

The derivative step is ``mean(diff(t))`` of ``t = arange(T) * 0.1``, as NAVSIM computes it.

``savgol_filter`` is linear in its input (for fixed window, order, derivative and length), so each
filter is applied as the ``(T, T)`` matrix that SciPy itself produces from the identity, one matrix
product for all proposals. This is SciPy's filter to the last few ulps (summation order differs),
well below the 8-decimal rounding NAVSIM applies before the bounds.

The matrices of NAVSIM's 41 states are stored in ``navsafe/resources/savgol/savgol_matrices.npz``
(computed by ``savgol_filter``: ``scripts/build_savgol_matrices.py``; a test compares them with
SciPy's), so scoring does not import ``scipy.signal``, which costs about 1 s in every process that
scores. Any other length or window is computed with SciPy on first use.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from navsafe.geometry import planar_norm
from navsafe.pdms.config import DEFAULT_CONFIG, PDMSConfig
from navsafe.pdms.states import State


def _phase_unwrap(headings: np.ndarray) -> np.ndarray:
    """NAVSIM's ``phase_unwrap`` along the last axis: ``h - 2 pi cumsum(round(diff(h) / 2 pi))`` (in place
    on one contiguous copy; the same operations)."""
    two_pi = 2.0 * np.pi
    h = np.ascontiguousarray(headings)
    steps = h[..., 1:] - h[..., :-1]
    steps /= two_pi
    np.round(steps, out=steps)
    adjustments = np.zeros_like(h)
    np.cumsum(steps, axis=-1, out=adjustments[..., 1:])
    adjustments *= two_pi
    return h - adjustments


#: the stored matrices of NAVSIM's 41 states (see the module docstring)
STORED = Path(__file__).resolve().parents[1] / "resources" / "savgol" / "savgol_matrices.npz"


def matrix_name(n_time: int, window: int, poly_order: int, deriv: int = 0, delta: float = 1.0) -> str:
    """The key of one filter's matrix in :data:`STORED` (``delta`` exactly, as a float's hex)."""
    return f"T{n_time}_w{min(window, n_time)}_p{poly_order}_d{deriv}_delta{float(delta).hex()}"


@lru_cache(maxsize=1)
def stored_matrices() -> dict[str, np.ndarray]:
    """The matrices in :data:`STORED` by :func:`matrix_name` (empty when the file is missing)."""
    if not STORED.is_file():
        return {}
    with np.load(STORED, allow_pickle=False) as data:
        return {name: data[name] for name in data.files}


def scipy_savgol_matrix(n_time: int, window: int, poly_order: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    """``(T, T)`` matrix ``M`` with ``savgol_filter(y, ...) == y @ M.T`` (mode 'interp'), from SciPy."""
    from scipy.signal import savgol_filter  # imported only for a filter not stored

    window = min(window, n_time)
    return savgol_filter(np.eye(n_time), window_length=window, polyorder=poly_order, deriv=deriv,
                         delta=delta, axis=-1).T


@lru_cache(maxsize=32)
def savgol_matrix(n_time: int, window: int, poly_order: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    """``(T, T)`` matrix ``M`` with ``savgol_filter(y, ...) == y @ M.T`` (mode 'interp'): the stored
    one where there is one, else SciPy's."""
    matrix = stored_matrices().get(matrix_name(n_time, window, poly_order, deriv, delta))
    if matrix is None:
        matrix = scipy_savgol_matrix(n_time, window, poly_order, deriv, delta)
    matrix = np.ascontiguousarray(matrix, dtype=np.float64)
    matrix.setflags(write=False)
    return matrix


def derivative_step_s(n_time: int, config: PDMSConfig = DEFAULT_CONFIG) -> float:
    """NAVSIM's derivative step: ``mean(diff(t))`` of ``t = arange(T) * interval``."""
    time_s = np.arange(0, n_time).astype(np.float64) * config.interval_s
    return float(np.diff(time_s).mean())


def comfort_filter_keys(n_time: int, config: PDMSConfig = DEFAULT_CONFIG) -> list[tuple]:
    """The ``(n_time, window, poly_order, deriv, delta)`` of every filter :func:`comfort_checks` uses."""
    poly, dx = config.comfort_poly_order, derivative_step_s(n_time, config)
    pre, yaw = config.comfort_accel_presmooth_window, config.comfort_yaw_window
    return [(n_time, n_time, poly, 0, 1.0), (n_time, pre, poly, 0, 1.0), (n_time, n_time, poly, 1, dx),
            (n_time, yaw, config.comfort_yaw_accel_poly_order, 2, dx), (n_time, yaw, poly, 1, dx)]


def _apply(signal: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    return signal @ matrix.T


@lru_cache(maxsize=32)
def savgol_pair_matrix(n_time: int, first: tuple, second: tuple) -> np.ndarray:
    """``(T, 2 T)`` ``[M1.T | M2.T]`` of two :func:`savgol_matrix` filters, each given as its
    ``(window, poly_order, deriv, delta)``: both filters of one signal in one matrix product."""
    out = np.ascontiguousarray(np.hstack([savgol_matrix(n_time, *first).T, savgol_matrix(n_time, *second).T]))
    out.setflags(write=False)
    return out


def _apply_pair(signal: np.ndarray, first: tuple, second: tuple) -> tuple[np.ndarray, np.ndarray]:
    """``signal`` filtered by two :func:`savgol_matrix` filters (see :func:`savgol_pair_matrix`)."""
    n_time = signal.shape[-1]
    both = signal @ savgol_pair_matrix(n_time, first, second)
    return both[..., :n_time], both[..., n_time:]


def _within(values: np.ndarray, low: float, high: float) -> np.ndarray:
    return np.all((values > low) & (values < high), axis=-1)


def comfort_checks(states: np.ndarray, config: PDMSConfig = DEFAULT_CONFIG) -> np.ndarray:
    """``(N, 6) bool``: lon accel, lat accel, jerk magnitude, lon jerk, yaw accel, yaw rate within bounds."""
    n_time = states.shape[1]
    dec = config.comfort_decimals
    poly = config.comfort_poly_order
    dx = derivative_step_s(n_time, config)
    ax = states[..., State.ACCELERATION_X]
    ay = states[..., State.ACCELERATION_Y]

    def accel(signal: np.ndarray, window: int) -> np.ndarray:
        return np.round(_apply(signal, savgol_matrix(n_time, window, poly)), dec)

    def derivative(signal: np.ndarray, window: int, poly_order: int, deriv: int) -> np.ndarray:
        return _apply(signal, savgol_matrix(n_time, window, poly_order, deriv, dx))

    pre = config.comfort_accel_presmooth_window
    # filters of one signal share one product: (N, T) @ (T, 2 T)
    lon_accel, lon_pre = _apply_pair(ax, (n_time, poly, 0, 1.0), (pre, poly, 0, 1.0))
    lon_accel, lon_pre = np.round(lon_accel, dec), np.round(lon_pre, dec)
    if len(ay) > 1 and np.array_equal(ay, np.broadcast_to(ay[:1], ay.shape)):
        # one lateral profile for all rows (the rollout keeps ay = 0 after the logged first step)
        lat_accel = np.broadcast_to(accel(ay[:1], n_time), ay.shape)
    else:
        lat_accel = accel(ay, n_time)
    jerk_mag = np.round(derivative(accel(planar_norm(ax, ay), pre), n_time, poly, 1), dec)
    lon_jerk = np.round(derivative(lon_pre, n_time, poly, 1), dec)
    headings = _phase_unwrap(states[..., State.HEADING])
    yaw_window = config.comfort_yaw_window
    yaw_accel, yaw_rate = _apply_pair(headings, (yaw_window, config.comfort_yaw_accel_poly_order, 2, dx),
                                      (yaw_window, poly, 1, dx))
    yaw_accel, yaw_rate = np.round(yaw_accel, dec), np.round(yaw_rate, dec)

    return np.stack(
        [
            _within(lon_accel, config.min_lon_accel_mps2, config.max_lon_accel_mps2),
            _within(lat_accel, -config.max_abs_lat_accel_mps2, config.max_abs_lat_accel_mps2),
            _within(jerk_mag, -config.max_abs_mag_jerk_mps3, config.max_abs_mag_jerk_mps3),
            _within(lon_jerk, -config.max_abs_lon_jerk_mps3, config.max_abs_lon_jerk_mps3),
            _within(yaw_accel, -config.max_abs_yaw_accel_radps2, config.max_abs_yaw_accel_radps2),
            _within(yaw_rate, -config.max_abs_yaw_rate_radps, config.max_abs_yaw_rate_radps),
        ],
        axis=-1,
    )


def comfort(states: np.ndarray, config: PDMSConfig = DEFAULT_CONFIG) -> np.ndarray:
    """``(N,)`` 1.0 if all six comfort checks hold at all steps, else 0.0."""
    return comfort_checks(states, config).all(axis=-1).astype(np.float64)
