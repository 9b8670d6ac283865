"""Write navsafe/resources/savgol/savgol_matrices.npz: the (T, T) Savitzky-Golay matrices of the
comfort metric for NAVSIM's 41 simulated states, computed by scipy.signal.savgol_filter itself.

Scoring reads them instead of importing scipy.signal (about 1 s in every process that scores).
``python scripts/build_savgol_matrices.py [--check]``: --check compares the stored matrices with
scipy's and exits 1 when they differ.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from navsafe.pdms import comfort  # noqa: E402
from navsafe.pdms.config import DEFAULT_CONFIG  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--check", action="store_true")
    a = ap.parse_args()
    keys = comfort.comfort_filter_keys(DEFAULT_CONFIG.num_poses + 1, DEFAULT_CONFIG)
    computed = {comfort.matrix_name(*k): comfort.scipy_savgol_matrix(*k) for k in keys}
    if a.check:
        stored = comfort.stored_matrices()
        bad = [k for k in computed if k not in stored or not np.allclose(stored[k], computed[k], rtol=0, atol=1e-13)]
        print(f"{len(computed)} matrices, {len(bad)} differ from scipy's: {bad}")
        sys.exit(1 if bad else 0)
    comfort.STORED.parent.mkdir(parents=True, exist_ok=True)
    np.savez(comfort.STORED, **computed)
    print(f"wrote {len(computed)} matrices to {comfort.STORED}")


if __name__ == "__main__":
    main()
