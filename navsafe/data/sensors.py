"""Sensor blobs: camera JPEGs and merged lidar PCDs under ``sensor_blobs/<split>/``.

Paths inside a log are relative to ``sensor_blobs/<split>``: ``<log>/CAM_F0/<token>.jpg`` and
``<log>/MergedPointCloud/<token>.pcd``. Images load as ``(H, W, 3)`` uint8; point clouds as
``(n_fields, n)`` float32, which for NAVSIM's merged cloud is ``(6, n)``: x, y, z (lidar frame,
m), intensity, ring, lidar_info.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from navsafe.errors import NavsafeError

PCD_FIELDS: tuple[str, ...] = ("x", "y", "z", "intensity", "ring", "lidar_info")
_PCD_TYPES = {("F", 4): np.float32, ("F", 8): np.float64, ("U", 1): np.uint8, ("U", 2): np.uint16,
              ("U", 4): np.uint32, ("I", 1): np.int8, ("I", 2): np.int16, ("I", 4): np.int32}


class SensorFormatError(NavsafeError):
    """A sensor file that cannot be read; the message names the file."""


def read_image(path: str | Path) -> np.ndarray:
    """Read a camera image as ``(H, W, 3)`` uint8 RGB."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as img:
            return np.asarray(img.convert("RGB"))
    except (OSError, UnidentifiedImageError) as exc:
        raise SensorFormatError(f"{path}: cannot read camera image ({exc})") from None


def write_image(path: str | Path, image: np.ndarray, quality: int = 90) -> Path:
    """Write an ``(H, W, 3)`` uint8 image as JPEG (deterministic for equal input)."""
    from PIL import Image

    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise NavsafeError(f"write_image({path}): expected (H, W, 3) uint8, got {image.shape} {image.dtype}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(image).save(path, format="JPEG", quality=quality)
    return path


def read_pcd(path: str | Path) -> np.ndarray:
    """Read a PCD file (``DATA binary`` or ``ascii``) as ``(n_fields, n)`` float32."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise SensorFormatError(f"{path}: cannot read point cloud ({exc.strerror or exc})") from None
    header: dict[str, list[str]] = {}
    offset = 0
    while True:
        end = raw.find(b"\n", offset)
        if end < 0:
            raise SensorFormatError(f"{path}: PCD header ends before DATA")
        line = raw[offset:end].decode("ascii", errors="replace").strip()
        offset = end + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        header[key.upper()] = values
        if key.upper() == "DATA":
            break
    try:
        fields = header["FIELDS"]
        sizes = [int(s) for s in header["SIZE"]]
        types = header["TYPE"]
        counts = [int(c) for c in header.get("COUNT", ["1"] * len(fields))]
        n_points = int(header["POINTS"][0])
        mode = header["DATA"][0].lower()
    except (KeyError, IndexError, ValueError) as exc:
        raise SensorFormatError(f"{path}: PCD header lacks or misstates {exc}") from None
    if any(c != 1 for c in counts):
        raise SensorFormatError(f"{path}: PCD fields with COUNT != 1 are not supported")
    try:
        dtype = np.dtype([(f, _PCD_TYPES[(t, s)]) for f, t, s in zip(fields, types, sizes)])
    except KeyError as exc:
        raise SensorFormatError(f"{path}: unsupported PCD field type {exc}") from None
    if mode == "binary":
        body = raw[offset : offset + dtype.itemsize * n_points]
        if len(body) != dtype.itemsize * n_points:
            raise SensorFormatError(f"{path}: truncated PCD ({len(body)} of {dtype.itemsize * n_points} bytes)")
        records = np.frombuffer(body, dtype=dtype)
        return np.stack([records[f].astype(np.float32) for f in fields])
    if mode == "ascii":
        values = np.loadtxt(io_lines(raw[offset:]), dtype=np.float64, ndmin=2)
        if values.shape != (n_points, len(fields)):
            raise SensorFormatError(f"{path}: PCD ascii body has shape {values.shape}, expected {(n_points, len(fields))}")
        return values.T.astype(np.float32)
    raise SensorFormatError(f"{path}: unsupported PCD DATA mode {mode!r}")


def io_lines(body: bytes) -> list[str]:
    return [ln for ln in body.decode("ascii").splitlines() if ln.strip()]


def write_pcd(path: str | Path, points: np.ndarray, fields: tuple[str, ...] = PCD_FIELDS) -> Path:
    """Write ``(n_fields, n)`` points as a binary float32 PCD with the standard 10 header keys."""
    points = np.asarray(points, dtype=np.float32)
    if points.ndim != 2 or points.shape[0] != len(fields):
        raise NavsafeError(f"write_pcd({path}): expected ({len(fields)}, n) points, got {points.shape}")
    n = points.shape[1]
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\n"
        "VERSION 0.7\n"
        f"FIELDS {' '.join(fields)}\n"
        f"SIZE {' '.join(['4'] * len(fields))}\n"
        f"TYPE {' '.join(['F'] * len(fields))}\n"
        f"COUNT {' '.join(['1'] * len(fields))}\n"
        f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA binary\n"
    )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(header.encode("ascii") + np.ascontiguousarray(points.T).tobytes())
    tmp.replace(path)
    return path
