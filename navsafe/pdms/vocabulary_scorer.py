"""One fixed set of trajectories (a planning vocabulary) scored in many scenes, its fixed work done once.

:func:`~navsafe.pdms.api.score_trajectories` interpolates every trajectory into the global frame and
fits the tracker's velocity and curvature profiles there, scene after scene. For a vocabulary, whose
trajectories are the same ego-frame poses in every scene, that work does not depend on the scene: the
tracker and the kinematic bicycle are invariant under a rigid motion of the whole scene (lateral and
heading errors, speeds, curvatures), so :class:`VocabularyScorer` interpolates and fits once, with the
initial pose at the origin, rolls out from there with the scene's initial speed, acceleration,
steering angle and yaw rate, and moves the rollouts onto the scene's initial pose before scoring
them against the scene's map and tracks exactly as ``score_trajectories`` does. The PDM-Closed
reference is simulated in the global frame, as ``navsafe eval`` simulates it.

What depends on the scene besides its initial state is NAVSIM's int-microsecond truncation of the
knot and sample times (the timestamp's fraction of a microsecond moves them by 1 us): the fixed work
is kept per truncation pattern (a handful of patterns occur; 5 over 2,000 random timestamps for
40 poses at 0.1 s), at most ``max_plans`` of them, least recently used dropped first.

Same mathematics, not the same last bits: NAVSIM computes in global coordinates (about 3.7e5 m in
the world's maps), whose differences of nearby poses keep ~10 fewer significant digits than the same
differences taken at the origin. For moving trajectories that changes rollouts by ~1e-9 m. For those
braking to a standstill it does not stay small: near zero speed the curvature fit divides heading
noise by the speed, and the two frames' rollouts part by up to millimetres (0.22 m once), enough to
move a footprint corner across a lane edge (16 of 37.9 M target rows changed a subscore when every
trajectory was rolled out from the origin). So trajectories whose fitted reference speed falls below
``EXACT_BELOW_MPS`` (0.2 m/s; 24 % of ``hydra_mdp_8192``) are interpolated and tracked in the
scene's frame each time, bit for bit as ``score_trajectories`` does, and only the others use the
plan. Measured against ``score_trajectories`` on 40 tokens x 8192 trajectories of the mini world
(327,680 rows): every NC, DAC, DDC, TTC and C equal; EP within 3.8e-10, PDMS within 1.6e-10, raw
progress within 7.1e-9 m (``docs/metrics.md`` has the whole train split).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pandas as pd
import shapely

from navsafe.errors import NavsafeError
from navsafe.geometry import wrap_angle
from navsafe.pdms.api import ScoringContext, _blas_limit, hint_query_region, validated_trajectories
from navsafe.pdms.config import DEFAULT_CONFIG, PDMSConfig
from navsafe.pdms.interpolation import interpolate_poses, knot_times_us, sample_times_us
from navsafe.pdms.scorer import aggregate, score_states
from navsafe.pdms.simulation import _channel_major, rollout_steps, simulate_with_trig
from navsafe.pdms.states import RESULT_COLUMNS, State
from navsafe.pdms.tracker import BatchLQRTracker, fit_profiles

#: Plans (one per truncation pattern) kept by default; each holds ~7 kB per planned trajectory (43 MB for
#: hydra_mdp_8192, whose 6,257 trajectories above ``EXACT_BELOW_MPS`` are planned).
DEFAULT_MAX_PLANS = 6
#: Trajectories whose fitted reference speed falls below this somewhere are rolled out in the global
#: frame, as ``score_trajectories`` does: see :class:`VocabularyScorer`.
EXACT_BELOW_MPS = 0.2

_POSE_CHANNELS = (State.X, State.Y, State.HEADING)


@dataclass(frozen=True)
class _Plan:
    """The fixed work of one truncation pattern.

    ``origin_rows``: index arrays into the vocabulary, one per batch, with their trackers
    ``origin_trackers`` (references interpolated from the origin); ``exact_rows``: the trajectories
    interpolated and tracked in each scene's own frame."""

    origin_rows: list[np.ndarray]
    origin_trackers: list[BatchLQRTracker]
    exact_rows: np.ndarray


class VocabularyScorer:
    """NAVSIM v1.1 PDM Score of one fixed set of ego-frame trajectories, scene after scene.

    ``VocabularyScorer(vocab_poses, interval_s=0.1).score(context)`` gives the table
    ``score_trajectories(vocab_poses, context, interval_s=0.1)`` gives, to the rounding stated in the
    module docstring, in less time (``benchmarks/bench_targets.py --compare``; ``docs/metrics.md``).
    Trajectories braking to a standstill (fitted reference speed below ``EXACT_BELOW_MPS``) are
    interpolated and tracked in each scene's frame, the others once from the origin (module docstring).
    A plan holds ~7 kB per planned trajectory (43 MB for ``hydra_mdp_8192``). One scorer per process
    or thread: its trackers keep scratch arrays (``navsafe.parallel`` workers each build their own).

    Args:
        trajectories: ``(N, K, 3)`` rear-axle poses (x, y, heading), ego frame, at ``interval_s,
            2 interval_s, ..., K interval_s``; ``K * interval_s`` must be NAVSIM's horizon (4 s).
        interval_s: pose spacing.
        batch_size: trajectories per simulation and scoring batch (bounds memory).
        max_plans: truncation patterns whose fixed work is kept (see the module docstring).
        config: the PDMS constants; every scored context must carry the same.
    """

    def __init__(self, trajectories: np.ndarray, interval_s: float = 0.5, batch_size: int = 2048,
                 max_plans: int = DEFAULT_MAX_PLANS, config: PDMSConfig = DEFAULT_CONFIG):
        if batch_size < 1:
            raise NavsafeError("batch_size: must be >= 1")
        if max_plans < 1:
            raise NavsafeError("max_plans: must be >= 1")
        traj = validated_trajectories(trajectories, interval_s, config).copy()
        traj.setflags(write=False)
        self.trajectories = traj
        self.interval_s = float(interval_s)
        self.batch_size = int(batch_size)
        self.max_plans = int(max_plans)
        self.config = config
        # the poses' convex hull: its corners bound the poses under any rigid motion (the map's query hint)
        hull = shapely.convex_hull(shapely.multipoints(traj[..., :2].reshape(-1, 2))) if len(traj) else None
        self._hull_xy = np.zeros((0, 2)) if hull is None else shapely.get_coordinates(hull)
        self._plans: OrderedDict[bytes, _Plan] = OrderedDict()
        self.plans_built = 0  # how many plans were built (misses), for tests and benchmarks

    def __len__(self) -> int:
        return len(self.trajectories)

    def pattern_key(self, timestamp_us: int) -> bytes:
        """The knot and sample times relative to ``timestamp_us``: all the interpolation takes from it."""
        ts = int(timestamp_us)
        knots = knot_times_us(self.trajectories.shape[1], self.interval_s, ts)
        samples = sample_times_us(ts, int(knots[-1]), self.config, ts)
        return np.concatenate([knots - ts, samples - ts]).astype(np.int64).tobytes()

    def _plan(self, timestamp_us: int) -> _Plan:
        """The trackers of the trajectories interpolated from the origin, one per batch, and the rows
        kept for the scene's frame."""
        key = self.pattern_key(timestamp_us)
        plan = self._plans.get(key)
        if plan is not None:
            self._plans.move_to_end(key)
            return plan
        origin = np.zeros(len(State), dtype=np.float64)  # only the initial pose enters the interpolation
        refs = np.empty(self.trajectories.shape[:1] + (self.config.num_poses + 1, 3), dtype=np.float64)
        slow = np.zeros(len(self.trajectories), dtype=bool)
        for start in range(0, len(self.trajectories), self.batch_size):
            chunk = slice(start, start + self.batch_size)
            refs[chunk] = interpolate_poses(self.trajectories[chunk], origin, self.interval_s, int(timestamp_us),
                                            self.config)
            velocity_mps, _ = fit_profiles(refs[chunk], self.config)
            slow[chunk] = velocity_mps.min(axis=1) < EXACT_BELOW_MPS
        fast = np.flatnonzero(~slow)
        rows = [fast[i : i + self.batch_size] for i in range(0, len(fast), self.batch_size)]
        plan = _Plan(rows, [BatchLQRTracker(refs[r], self.config) for r in rows], np.flatnonzero(slow))
        self._plans[key] = plan
        self.plans_built += 1
        while len(self._plans) > self.max_plans:
            self._plans.popitem(last=False)
        return plan

    def rollouts(self, context: ScoringContext) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
        """The simulated batches of one scene: ``(rows, states, cos, sin)`` with ``rows (B,)`` indices
        into the trajectories, ``states (B + 1, T, len(State))`` global frame, the PDM-Closed reference
        in row 0 (as ``simulate_with_trig`` returns a batch of ``with_reference``), ``cos``, ``sin``
        ``(B + 1, T)`` of the headings."""
        cfg = self.config
        init = np.asarray(context.initial_state, dtype=np.float64)
        plan = self._plan(context.timestamp_us)
        ref_states, ref_cos, ref_sin = simulate_with_trig(context.reference_states[None, :, : State.HEADING + 1],
                                                          init, cfg)
        reference = (ref_states[0], ref_cos[0], ref_sin[0])
        origin_state = init.copy()
        origin_state[list(_POSE_CHANNELS)] = 0.0
        for rows, tracker in zip(plan.origin_rows, plan.origin_trackers):
            steps, trig = rollout_steps(tracker, origin_state, cfg)
            yield (rows, *_with_reference(steps, trig, init, *reference, from_origin=True))
        for start in range(0, len(plan.exact_rows), self.batch_size):
            rows = plan.exact_rows[start : start + self.batch_size]
            refs = interpolate_poses(self.trajectories[rows], init, self.interval_s, context.timestamp_us, cfg)
            # the structured curvature solve, as score_trajectories's batches of >= 63 trajectories use
            tracker = BatchLQRTracker(refs, cfg, structured_fit=True)
            steps, trig = rollout_steps(tracker, init, cfg)
            yield (rows, *_with_reference(steps, trig, init, *reference, from_origin=False))

    def score(self, context: ScoringContext) -> pd.DataFrame:
        """The table of :func:`~navsafe.pdms.api.score_trajectories` for this scene (same columns and rows)."""
        cfg = self.config
        if context.config != cfg:
            raise NavsafeError("context: its PDMSConfig differs from the VocabularyScorer's; build a scorer with it")
        table = np.zeros((len(self.trajectories), len(RESULT_COLUMNS)), dtype=np.float64)
        if len(self.trajectories):
            hint_query_region(self._hull_xy, context)
            with _blas_limit():
                for rows, states, cos, sin in self.rollouts(context):
                    part = aggregate(score_states(states, context.observation, context.map_context, cfg,
                                                  (cos, sin)), cfg)
                    table[rows] = np.column_stack([part[c] for c in RESULT_COLUMNS])
        return pd.DataFrame(table, columns=pd.Index(RESULT_COLUMNS))


def _with_reference(steps: np.ndarray, trig: np.ndarray, init: np.ndarray, ref_states: np.ndarray,
                    ref_cos: np.ndarray, ref_sin: np.ndarray,
                    from_origin: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rollouts (moved from the origin onto the initial pose where ``from_origin``) with the reference in row 0.

    Args:
        steps: ``(9, T - 1, N)`` and ``trig (2, T, N)`` from :func:`rollout_steps`, in the origin's frame
            (``from_origin``) or already in the global frame.
        init: ``(len(State),)`` the initial state, global frame.
        ref_states: ``(T, len(State))`` the simulated reference and its ``ref_cos``, ``ref_sin`` ``(T,)``.
    Returns:
        ``states (N + 1, T, len(State))`` (a view of a channel-major array, as ``simulate_with_trig``
        returns them), ``cos`` and ``sin`` ``(N + 1, T)`` of the headings, global frame.
    """
    n, t_len = steps.shape[2], trig.shape[1]
    ce, se = trig[0], trig[1]  # (T, N)
    placed: dict[int, np.ndarray] = {}
    if from_origin:
        x0, y0, h0 = (float(init[c]) for c in _POSE_CHANNELS)
        c0, s0 = np.cos(h0), np.sin(h0)
        ex, ey = steps[0], steps[1]  # (T - 1, N), contiguous
        gx = c0 * ex
        gx -= s0 * ey
        gx += x0
        gy = s0 * ex
        gy += c0 * ey
        gy += y0
        placed = {State.X: gx, State.Y: gy, State.HEADING: wrap_angle(steps[2] + h0)}
        ce, se = ce * c0 - se * s0, se * c0 + ce * s0  # cos, sin of h + h0
    states = _channel_major(steps, init, n, t_len, reference=ref_states, replaced=placed)
    cos = np.empty((n + 1, t_len), dtype=np.float64)
    sin = np.empty((n + 1, t_len), dtype=np.float64)
    cos[0], sin[0] = ref_cos, ref_sin
    cos[1:] = ce.T
    sin[1:] = se.T
    return states, cos, sin
