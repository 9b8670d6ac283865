"""How synthetic data is marked: a ``SYNTHETIC.json`` beside ``navsim_logs/`` of the data root.

Every command that reads a data root carrying this marker says so in its output (tables,
pictures, reports, manifests)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

MARKER_FILE = "SYNTHETIC.json"


def write_marker(data_root: str | Path, info: dict[str, Any]) -> Path:
    path = Path(data_root) / MARKER_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"synthetic": True, **info}, indent=2, sort_keys=True) + "\n")
    return path


def read_marker(data_root: str | Path) -> dict[str, Any] | None:
    path = Path(data_root) / MARKER_FILE
    if not path.is_file():
        return None
    return json.loads(path.read_text())


def synthetic_label(data_root: str | Path) -> str | None:
    """A one-line label for outputs made from ``data_root``, or None for real data."""
    info = read_marker(data_root)
    if info is None:
        return None
    return f"SYNTHETIC DATA (navsafe embedded world, generator {info.get('generator', '?')}, seed {info.get('seed', '?')})"
