"""The stored Savitzky-Golay matrices equal SciPy's, and scoring does not import scipy.signal."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from navsafe.pdms import comfort
from navsafe.pdms.config import DEFAULT_CONFIG


def test_stored_matrices_are_scipys():
    keys = comfort.comfort_filter_keys(DEFAULT_CONFIG.num_poses + 1, DEFAULT_CONFIG)
    stored = comfort.stored_matrices()
    assert len(keys) == 5 and {comfort.matrix_name(*k) for k in keys} == set(stored)
    for key in keys:
        np.testing.assert_allclose(stored[comfort.matrix_name(*key)], comfort.scipy_savgol_matrix(*key),
                                   rtol=0, atol=1e-13)


def test_a_filter_not_stored_comes_from_scipy():
    from scipy.signal import savgol_filter

    y = np.random.default_rng(0).normal(size=(3, 17))
    got = y @ comfort.savgol_matrix(17, 7, 2, 1, 0.1).T
    np.testing.assert_allclose(got, savgol_filter(y, 7, 2, deriv=1, delta=0.1, axis=-1), atol=1e-12)


def test_scoring_a_trajectory_does_not_import_scipy_signal():
    code = ("import sys, numpy as np\n"
            "from navsafe.pdms.comfort import comfort\n"
            "states = np.zeros((2, 41, 11)); states[..., 3] = 5.0\n"
            "assert comfort(states).tolist() == [1.0, 1.0]\n"
            "print('scipy.signal' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
