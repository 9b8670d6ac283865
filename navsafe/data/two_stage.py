"""A two-stage set (NAVSIM v2's pseudo-simulation): per first-stage token its frame 0.5 s before and the
second-stage pairs, in NAVSIM's ``reactive_all_mapping`` layout (``config/common/train_test_split/navhard_two_stage.yaml``:
``[[now, prev, [[synthetic now, synthetic prev], ...]], ...]``), with the scene filters of both stages
beside it. :mod:`navsafe.world.second_stage` writes one for the embedded world.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import yaml

from navsafe.errors import NavsafeError

#: the log folder of the second-stage scenes (``navsim_logs/synthetic``, ``sensor_blobs/synthetic``)
SYNTHETIC_SPLIT = "synthetic"
#: NAVSIM v2 tells a synthetic scene by its token's length (``MetricCacheProcessor.compute_metric_cache``)
SYNTHETIC_TOKEN_LEN = 17


def is_synthetic_token(token: str) -> bool:
    return len(token) == SYNTHETIC_TOKEN_LEN


@dataclass(frozen=True)
class TwoStage:
    """A two-stage set: per first-stage token ``now`` its ``prev`` (0.5 s before) and the second-stage pairs
    ``(synthetic now, synthetic prev)``, one per offset; with the files it was written to."""

    mapping: tuple[tuple[str, str, tuple[tuple[str, str], ...]], ...]
    offsets_m: tuple[tuple[float, float], ...]
    path: Path | None = None

    @property
    def first_stage_tokens(self) -> list[str]:
        return list(dict.fromkeys(t for now, prev, _ in self.mapping for t in (prev, now)))

    @property
    def second_stage_tokens(self) -> list[str]:
        return list(dict.fromkeys(t for _, _, pairs in self.mapping for pair in pairs for t in pair[::-1]))

    def first_stage_filter_path(self) -> Path:
        return self.path.with_name(self.path.stem + "_first.yaml")

    def second_stage_filter_path(self) -> Path:
        return self.path.with_name(self.path.stem + "_synthetic.yaml")


def read_two_stage(path: str | Path) -> TwoStage:
    """A mapping file written by :func:`write_second_stage` (checked: every entry three fields, pairs of two)."""
    path = Path(path)
    if path.is_file() and path.stat().st_size > MAX_MAPPING_BYTES:
        raise NavsafeError(f"{path}: {path.stat().st_size} bytes, more than a mapping may have ({MAX_MAPPING_BYTES})")
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise NavsafeError(f"{path}: not a readable two-stage mapping ({exc})") from None
    raw = doc.get("reactive_all_mapping") if isinstance(doc, dict) else None
    if not isinstance(raw, list) or not raw:
        raise NavsafeError(f"{path}: field reactive_all_mapping must be a non-empty list")
    mapping = []
    for i, entry in enumerate(raw):
        if (not isinstance(entry, list) or len(entry) != 3 or not all(isinstance(x, str) for x in entry[:2])
                or not isinstance(entry[2], list) or not entry[2]
                or not all(isinstance(p, list) and len(p) == 2 and all(isinstance(x, str) for x in p) for p in entry[2])):
            raise NavsafeError(f"{path}: reactive_all_mapping[{i}]: expected [now, prev, [[synthetic now, synthetic prev], "
                               "...]] of token strings")
        mapping.append((entry[0], entry[1], tuple(tuple(p) for p in entry[2])))
    offsets = tuple(tuple(float(v) for v in o) for o in doc.get("offsets_m", ()))
    return TwoStage(tuple(mapping), offsets, path)



#: the largest mapping file read (a hostile or broken one is refused before parsing)
MAX_MAPPING_BYTES = 64 * 1024 * 1024
