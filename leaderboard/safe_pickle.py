"""A restricted unpickler for NAVSIM ``submission.pkl`` files, without NAVSIM or nuPlan installed.

A pickle can name any importable callable and have it called while loading (``os.system`` is the
classic), so :func:`pickle.load` must never see a submitted file. :class:`SubmissionUnpickler`
resolves only the globals such files contain, and refuses everything else with a one-line
:class:`UnsafePickleError` naming the module and class:

============================================================  ======================================
global in the pickle                                          resolved to
============================================================  ======================================
``navsim.common.dataclasses.Trajectory``                      :class:`PickledTrajectory` (stand-in)
``nuplan.planning.simulation.trajectory.trajectory_sampling``  :class:`PickledTrajectorySampling`
``.TrajectorySampling``                                       (stand-in)
``numpy[._]core.multiarray._reconstruct``, ``numpy.ndarray``,  numpy's own (they build arrays and
``numpy.dtype``, ``numpy[._]core.multiarray.scalar``,          dtypes from data; they run no code)
``numpy[._]core.numeric._frombuffer`` (pickle protocol 5)
``builtins`` set, frozenset, complex, bytearray, and the        the builtin type
plain containers/scalars (dict, list, tuple, str, bytes,
int, float, bool)
``_codecs.encode`` (how protocol 2 writes bytes)              latin-1 encoding of a str only
============================================================  ======================================

The stand-ins keep the state they are given and never execute anything.
"""

from __future__ import annotations

import io
import pickle
from typing import Any

import numpy as np

from navsafe import limits
from navsafe.errors import NavsafeError

try:  # numpy >= 2 keeps these in numpy._core; numpy.core is a deprecated alias there
    from numpy._core import multiarray as _multiarray
    from numpy._core import numeric as _numeric

    _reconstruct, _scalar, _frombuffer = _multiarray._reconstruct, _multiarray.scalar, _numeric._frombuffer
except (ImportError, AttributeError):  # numpy 1.x
    from numpy.core import multiarray as _multiarray
    from numpy.core import numeric as _numeric

    _reconstruct, _scalar, _frombuffer = _multiarray._reconstruct, _multiarray.scalar, _numeric._frombuffer

NAVSIM_TRAJECTORY = ("navsim.common.dataclasses", "Trajectory")
NUPLAN_SAMPLING = ("nuplan.planning.simulation.trajectory.trajectory_sampling", "TrajectorySampling")
ALLOWED_TEXT = "only NAVSIM Trajectory, nuPlan TrajectorySampling, numpy arrays and builtin containers are allowed"


class UnsafePickleError(NavsafeError, pickle.UnpicklingError):
    """A pickle names a global that is not on the allow-list."""


class _StandIn:
    """Base of the stand-ins: created by pickle's NEWOBJ (``cls.__new__(cls)``), filled by BUILD
    through :meth:`__setstate__`. Keeps the state dict; runs nothing."""

    _fields: tuple[str, ...] = ()

    def __init__(self, **kwargs: Any) -> None:
        unknown = set(kwargs) - set(self._fields)
        if unknown:
            raise pickle.UnpicklingError(f"{type(self).__name__}: unexpected arguments {sorted(unknown)}")
        self.__setstate__(kwargs)

    def __setstate__(self, state: Any) -> None:
        if isinstance(state, tuple) and len(state) == 2:  # (dict state, slot state), as pickle has it
            merged: dict[Any, Any] = {}
            for part in state:
                if part is not None and not isinstance(part, dict):
                    raise pickle.UnpicklingError(f"{type(self).__name__}: state is not a dict")
                merged.update(part or {})
            state = merged
        if not isinstance(state, dict):
            raise pickle.UnpicklingError(f"{type(self).__name__}: state is a {type(state).__name__}, not a dict")
        object.__setattr__(self, "state", dict(state))

    def get(self, name: str, default: Any = None) -> Any:
        return getattr(self, "state", {}).get(name, default)


class PickledTrajectory(_StandIn):
    """Stand-in for ``navsim.common.dataclasses.Trajectory``: ``poses`` (whatever was pickled,
    normally an ``(8, 3)`` array) and ``trajectory_sampling``."""

    _fields = ("poses", "trajectory_sampling")

    @property
    def poses(self) -> Any:
        return self.get("poses")

    @property
    def trajectory_sampling(self) -> Any:
        return self.get("trajectory_sampling")


class PickledTrajectorySampling(_StandIn):
    """Stand-in for nuPlan's ``TrajectorySampling`` (``num_poses``, ``time_horizon``,
    ``interval_length``), values as pickled (None when absent)."""

    _fields = ("num_poses", "time_horizon", "interval_length")

    @property
    def num_poses(self) -> Any:
        return self.get("num_poses")

    @property
    def time_horizon(self) -> Any:
        return self.get("time_horizon")

    @property
    def interval_length(self) -> Any:
        return self.get("interval_length")


def _codecs_encode(obj: Any, encoding: str = "utf-8", errors: str = "strict") -> bytes:
    """Protocol 2 writes ``bytes`` as ``_codecs.encode(str, 'latin1')``: allow exactly that."""
    if not isinstance(obj, str) or encoding.lower().replace("-", "") != "latin1" or errors != "strict":
        raise pickle.UnpicklingError("_codecs.encode: only latin-1 encoding of a str is allowed")
    return obj.encode("latin-1")


def _from_data(kind: type) -> Any:
    """``bytes`` / ``bytearray`` that refuse a count: ``bytes(500_000_000)`` is a 40-byte pickle
    that builds 500 MB; from data (a str, bytes, a list of ints) they are as large as the file."""

    def build(*args: Any) -> Any:
        if args and isinstance(args[0], int):
            raise UnsafePickleError(f"refuses {kind.__name__}({args[0]}) (a buffer made from a count, not from data)")
        return kind(*args)

    build.__name__ = kind.__name__
    return build


def _array_elements(shape: Any) -> int:
    """Elements of an array of ``shape`` (an int or a sequence of ints), refusing anything else."""
    dims = (shape,) if isinstance(shape, int) else tuple(shape) if isinstance(shape, (tuple, list)) else None
    if dims is None or not all(isinstance(d, int) and d >= 0 for d in dims):
        raise UnsafePickleError(f"refuses an array of shape {str(shape)[:60]}")
    n = 1
    for d in dims:
        n *= d
    return n


def _ndarray(shape: Any = (), *args: Any, **kwargs: Any) -> np.ndarray:
    """``numpy.ndarray`` as a pickle may call it, with the size checked against the file-size
    limit first (``ndarray((10**12,))`` would allocate without any data)."""
    limits.check("file_bytes", "an array in the pickle", _array_elements(shape) * 8)
    return np.ndarray(shape, *args, **kwargs)


def _reconstruct_checked(cls: Any, shape: Any, *args: Any) -> np.ndarray:
    """numpy's ``_reconstruct`` (how arrays pickle: an empty array, then BUILD with the data); the
    class the pickle names (``numpy.ndarray``, resolved to :func:`_ndarray`) is numpy's own."""
    limits.check("file_bytes", "an array in the pickle", _array_elements(shape) * 8)
    if cls is not _ndarray:
        raise UnsafePickleError("refuses _reconstruct of anything but numpy.ndarray")
    return _reconstruct(np.ndarray, shape, *args)


_BUILTINS = {name: getattr(__import__("builtins"), name) for name in (
    "dict", "list", "tuple", "set", "frozenset", "str", "int", "float", "complex", "bool")}
_BUILTINS.update(bytes=_from_data(bytes), bytearray=_from_data(bytearray))

ALLOWED: dict[tuple[str, str], Any] = {
    NAVSIM_TRAJECTORY: PickledTrajectory,
    NUPLAN_SAMPLING: PickledTrajectorySampling,
    ("numpy", "ndarray"): _ndarray,
    ("numpy", "dtype"): np.dtype,
    ("_codecs", "encode"): _codecs_encode,
    **{(f"numpy.{core}.multiarray", "_reconstruct"): _reconstruct_checked for core in ("core", "_core")},
    **{(f"numpy.{core}.multiarray", "scalar"): _scalar for core in ("core", "_core")},
    **{(f"numpy.{core}.numeric", "_frombuffer"): _frombuffer for core in ("core", "_core")},
    **{("builtins", name): value for name, value in _BUILTINS.items()},
    **{("__builtin__", name): value for name, value in _BUILTINS.items()},  # protocol 0-2 from Python 2
}
"""``(module, name)`` -> what a pickle's global resolves to; nothing else is ever imported."""


class SubmissionUnpickler(pickle.Unpickler):
    """:class:`pickle.Unpickler` that resolves only the :data:`ALLOWED` globals."""

    def find_class(self, module: str, name: str) -> Any:
        try:
            return ALLOWED[(module, name)]
        except KeyError:
            raise UnsafePickleError(f"refuses to load class {module}.{name} ({ALLOWED_TEXT})") from None

    def persistent_load(self, pid: Any) -> Any:
        raise UnsafePickleError(f"refuses persistent id {pid!r} ({ALLOWED_TEXT})")


def safe_loads(data: bytes) -> Any:
    """Unpickle ``data`` with :class:`SubmissionUnpickler` (raises :class:`pickle.UnpicklingError`,
    :class:`UnsafePickleError` or whatever a malformed stream triggers; callers wrap)."""
    return SubmissionUnpickler(io.BytesIO(data)).load()
