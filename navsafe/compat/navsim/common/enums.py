"""NAVSIM's index enums of box, lidar and pose arrays (the layouts navsafe's arrays use)."""

from __future__ import annotations

from enum import IntEnum


class StateSE2Index(IntEnum):
    X = 0
    Y = 1
    HEADING = 2

    @classmethod
    def size(cls) -> int:
        return len(cls)


StateSE2Index.POINT = slice(StateSE2Index.X, StateSE2Index.Y + 1)  # x, y of a pose array


class BoundingBoxIndex(IntEnum):
    X = 0
    Y = 1
    Z = 2
    LENGTH = 3
    WIDTH = 4
    HEIGHT = 5
    HEADING = 6

    @classmethod
    def size(cls) -> int:
        return len(cls)


BoundingBoxIndex.POINT = slice(BoundingBoxIndex.X, BoundingBoxIndex.Y + 1)
BoundingBoxIndex.STATE_SE2 = [BoundingBoxIndex.X, BoundingBoxIndex.Y, BoundingBoxIndex.HEADING]
BoundingBoxIndex.DIMENSION = slice(BoundingBoxIndex.LENGTH, BoundingBoxIndex.HEIGHT + 1)


class LidarIndex(IntEnum):
    X = 0
    Y = 1
    Z = 2
    INTENSITY = 3
    RING = 4
    ID = 5

    @classmethod
    def size(cls) -> int:
        return len(cls)


LidarIndex.POSITION = slice(LidarIndex.X, LidarIndex.Z + 1)
