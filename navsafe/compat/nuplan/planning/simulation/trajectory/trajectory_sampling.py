"""nuplan's ``TrajectorySampling`` with its argument names, as navsafe's own class."""

from __future__ import annotations

from navsafe.data.scene import TrajectorySampling as _Sampling


class TrajectorySampling(_Sampling):
    """``TrajectorySampling(num_poses=None, time_horizon=None, interval_length=None)``: any two
    (nuplan's names; ``time_horizon`` and ``interval_length`` in seconds)."""

    def __init__(self, num_poses: int | None = None, time_horizon: float | None = None,
                 interval_length: float | None = None) -> None:
        super().__init__(num_poses, time_horizon, interval_length)
