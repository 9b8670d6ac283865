"""OpenScene / NAVSIM log pickles: ``navsim_logs/<split>/<log_name>.pkl``.

A log is a pickled ``list`` of frame dicts, one per 2 Hz key frame, in time order (spec §1.1;
keys and units in ``docs/data.md``). These are the only pickles navsafe touches:

* **reading** uses :class:`RestrictedUnpickler`, which admits the builtin containers and the few
  numpy reconstructors these files contain and nothing else, so a file that tries to import
  anything else fails before any of its code runs;
* **writing** (for the embedded world and fixtures, which must load in NAVSIM itself) emits the
  ``numpy.core.multiarray`` names numpy 1.x understands, even under numpy 2.
"""

from __future__ import annotations

import io
import pickle
import threading
import warnings
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from navsafe.errors import NavsafeError


class LogFormatError(NavsafeError):
    """A log pickle that cannot be read or lacks what NAVSIM needs; the message names the file."""


#: (module, name) pairs a NAVSIM log pickle may reference. numpy 1.x writes ``numpy.core``,
#: numpy 2 writes ``numpy._core``; both resolve to the same reconstructors.
_ALLOWED_GLOBALS: frozenset[tuple[str, str]] = frozenset(
    {
        ("numpy.core.multiarray", "_reconstruct"),
        ("numpy._core.multiarray", "_reconstruct"),
        ("numpy.core.multiarray", "scalar"),
        ("numpy._core.multiarray", "scalar"),
        # pickle protocol 5 (NAVSIM v2's Scene.save_to_disk: HIGHEST_PROTOCOL) rebuilds arrays from their bytes
        ("numpy.core.numeric", "_frombuffer"),
        ("numpy._core.numeric", "_frombuffer"),
        ("numpy", "ndarray"),
        ("numpy", "dtype"),
        ("collections", "OrderedDict"),
        ("builtins", "set"),
        ("builtins", "frozenset"),
        ("builtins", "complex"),
    }
)

#: Keys NAVSIM v1.1 reads from every frame (spec §1.1, marked ★). ``anns`` is optional (test splits).
REQUIRED_FRAME_KEYS: tuple[str, ...] = (
    "token", "timestamp", "log_name", "scene_token", "map_location", "roadblock_ids",
    "ego2global_translation", "ego2global_rotation", "ego_dynamic_state", "driving_command",
    "traffic_lights", "cams", "lidar_path",
)
ANNOTATION_KEYS: tuple[str, ...] = ("gt_boxes", "gt_names", "gt_velocity_3d", "instance_tokens", "track_tokens")


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickler that resolves only :data:`_ALLOWED_GLOBALS`; anything else raises."""

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) not in _ALLOWED_GLOBALS:
            raise pickle.UnpicklingError(f"refusing to load global {module}.{name}")
        if module in ("numpy.core.multiarray", "numpy.core.numeric"):  # numpy 2 keeps numpy.core only as an alias
            module = module.replace("numpy.core", "numpy._core") if hasattr(np, "_core") else module
        return super().find_class(module, name)


def read_log(path: str | Path) -> list[dict[str, Any]]:
    """Read one log pickle into its list of frame dicts, validating the keys NAVSIM reads.

    Raises:
        LogFormatError: one line naming the file (and frame / key) for a truncated, corrupt or
            unsafe file, or one missing required keys.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise LogFormatError(f"{path}: cannot read log ({exc.strerror or exc})") from None
    try:
        frames = RestrictedUnpickler(io.BytesIO(data)).load()
    except pickle.UnpicklingError as exc:
        raise LogFormatError(f"{path}: not a NAVSIM log pickle ({exc})") from None
    except (EOFError, ValueError, TypeError, AttributeError, IndexError, KeyError, ImportError,
            MemoryError, OverflowError) as exc:
        raise LogFormatError(f"{path}: truncated or corrupt log pickle ({type(exc).__name__}: {exc})") from None
    validate_log(frames, path)
    return frames


def validate_log(frames: Any, path: str | Path = "<memory>") -> None:
    """Check the structure NAVSIM relies on; raise :class:`LogFormatError` naming file, frame, key."""
    if not isinstance(frames, list):
        raise LogFormatError(f"{path}: expected a list of frame dicts, got {type(frames).__name__}")
    for i, frame in enumerate(frames):
        if not isinstance(frame, Mapping):
            raise LogFormatError(f"{path}: frame {i} is a {type(frame).__name__}, expected a dict")
        missing = [k for k in REQUIRED_FRAME_KEYS if k not in frame]
        if missing:
            token = frame.get("token", "?")
            raise LogFormatError(f"{path}: frame {i} (token {token}) lacks key(s) {', '.join(missing)}")
        if "anns" in frame and frame["anns"] is not None:
            missing = [k for k in ANNOTATION_KEYS if k not in frame["anns"]]
            if missing:
                raise LogFormatError(
                    f"{path}: frame {i} (token {frame['token']}) field anns lacks {', '.join(missing)}"
                )
        for key, size in (("ego2global_translation", 3), ("ego2global_rotation", 4), ("ego_dynamic_state", 4),
                          ("driving_command", 4)):
            if np.size(frame[key]) != size:
                raise LogFormatError(
                    f"{path}: frame {i} (token {frame['token']}) field {key} has {np.size(frame[key])} values, "
                    f"expected {size}"
                )
        _check_finite(path, i, frame)


#: numeric fields whose NaN or inf would silently poison poses, boxes and every score after them
_FINITE_FIELDS = ("ego2global_translation", "ego2global_rotation", "ego_dynamic_state",
                  "lidar2ego_translation", "lidar2ego_rotation")
_FINITE_ANN_FIELDS = ("gt_boxes", "gt_velocity_3d")


def _check_finite(path: str | Path, i: int, frame: Mapping[str, Any]) -> None:
    fields = [(key, frame[key]) for key in _FINITE_FIELDS if key in frame]
    anns = frame.get("anns") or {}
    fields += [(f"anns.{key}", anns[key]) for key in _FINITE_ANN_FIELDS if key in anns]
    for key, value in fields:
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise LogFormatError(f"{path}: frame {i} (token {frame['token']}) field {key} is not numeric") from None
        bad = ~np.isfinite(arr)
        if bad.any():
            where = np.argwhere(bad)[0]
            at = f" at index {tuple(int(x) for x in where)}" if arr.ndim else ""
            raise LogFormatError(f"{path}: frame {i} (token {frame['token']}) field {key} holds "
                                 f"{arr[tuple(where)] if arr.ndim else arr}{at} (must be finite)")
        if key == "ego2global_rotation" and not 0.5 < float(np.linalg.norm(arr)) < 2.0:
            raise LogFormatError(f"{path}: frame {i} (token {frame['token']}) field {key} is not a rotation "
                                 f"quaternion (norm {float(np.linalg.norm(arr)):.3g})")


class _Numpy1CompatPickler(pickle._Pickler):  # type: ignore[name-defined]
    """Pure-Python pickler that spells numpy globals as numpy 1.x does (``numpy.core``); the
    reference :func:`_dumps_numpy1` is tested against (one string object per renamed module, so
    that a repeated module name is memoised as the C pickler memoises it)."""

    _renamed: dict[str, str] = {}

    def save_global(self, obj: Any, name: str | None = None) -> None:
        module = getattr(obj, "__module__", None) or ""
        if module.startswith("numpy._core") and self.proto >= 4:
            qualname = name or obj.__qualname__
            self.save(self._renamed.setdefault(module, module.replace("numpy._core", "numpy.core", 1)))
            self.save(qualname)
            self.write(pickle.STACK_GLOBAL)
            self.memoize(obj)
            return
        super().save_global(obj, name)



#: the numpy 2 globals that a log of frames pickles (arrays and scalars), as numpy 1.x names them
_NUMPY1_GLOBALS = ("_reconstruct", "scalar")
_NUMPY1_LOCK = threading.Lock()


def _dumps_numpy1(obj: Any) -> bytes:
    """Protocol-4 pickle of ``obj`` with numpy's globals spelled ``numpy.core.multiarray``, by the C
    pickler: byte for byte what :class:`_Numpy1CompatPickler` writes (a test compares them), about
    8 times faster. For the one dump the two reconstructors' ``__module__`` reads ``numpy.core.
    multiarray`` (numpy 2 keeps that module as an alias holding the very same objects, which is what
    the pickler checks); the lock keeps two threads of this function apart, and the names are put
    back before it returns. Where a numpy build refuses the rename, the pure-Python pickler runs."""
    from numpy._core import multiarray

    funcs = [getattr(multiarray, name) for name in _NUMPY1_GLOBALS]
    with _NUMPY1_LOCK:
        old = [f.__module__ for f in funcs]
        try:
            for f in funcs:
                f.__module__ = "numpy.core.multiarray"
        except (AttributeError, TypeError):
            for f, m in zip(funcs, old):
                f.__module__ = m
            buffer = io.BytesIO()
            _Numpy1CompatPickler(buffer, protocol=4).dump(obj)
            return buffer.getvalue()
        try:
            with warnings.catch_warnings():  # numpy.core's alias warns when the pickler looks it up
                warnings.simplefilter("ignore", DeprecationWarning)
                return pickle.dumps(obj, protocol=4)
        finally:
            for f, m in zip(funcs, old):
                f.__module__ = m


def write_log(path: str | Path, frames: Iterable[Mapping[str, Any]]) -> Path:
    """Write frame dicts as a NAVSIM log pickle (protocol 4, loadable by numpy 1.x and 2.x).

    The file is written to ``<path>.tmp`` and renamed, so a crash never leaves a half log.
    """
    frames = [dict(f) for f in frames]
    validate_log(frames, path)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = _dumps_numpy1(frames)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(path)
    return path
