"""How synthetic data is marked (moved to :mod:`navsafe.data.root`; these names stay for old imports)."""

from __future__ import annotations

from navsafe.data.root import MARKER_FILE, read_marker, synthetic_label, write_marker

__all__ = ["MARKER_FILE", "read_marker", "synthetic_label", "write_marker"]
