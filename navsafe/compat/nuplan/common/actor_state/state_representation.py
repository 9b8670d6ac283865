"""nuplan's ``StateSE2`` (and ``Point2D``): a pose x, y (m) and heading (rad)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from navsafe.errors import NavsafeError


@dataclass
class Point2D:
    x: float
    y: float

    def array(self) -> np.ndarray:
        return np.array([self.x, self.y], dtype=np.float64)

    def __iter__(self):
        return iter((self.x, self.y))


@dataclass
class StateSE2(Point2D):
    heading: float

    @property
    def point(self) -> Point2D:
        return Point2D(self.x, self.y)

    def serialize(self) -> list[float]:
        return [self.x, self.y, self.heading]

    @staticmethod
    def deserialize(vector: list[float]) -> StateSE2:
        if len(vector) != 3:
            raise NavsafeError(f"StateSE2.deserialize: expected [x, y, heading], got {len(vector)} values")
        return StateSE2(float(vector[0]), float(vector[1]), float(vector[2]))

    def __iter__(self):
        return iter((self.x, self.y, self.heading))
