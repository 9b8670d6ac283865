"""Thin composition of the PDMS metrics over simulated states (NAVSIM ``PDMScorer.score_proposals``).

``score_states`` computes every per-proposal metric for a batch of simulated rollouts; ``aggregate``
turns them into NAVSIM's per-pair numbers, with row 0 of the batch as the PDM-Closed reference that
every other row is paired with.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from navsafe.errors import NavsafeError
from navsafe.pdms.areas import ego_areas
from navsafe.pdms.box_hits import ego_frame, rectangle_table
from navsafe.pdms.collisions import no_at_fault_collisions
from navsafe.pdms.comfort import comfort
from navsafe.pdms.config import DEFAULT_CONFIG, PDMSConfig
from navsafe.pdms.dac import drivable_area_compliance
from navsafe.pdms.ddc import driving_direction_compliance
from navsafe.pdms.footprint import ego_footprint
from navsafe.pdms.map_context import MapContext
from navsafe.pdms.observation import Observation
from navsafe.pdms.progress import pairwise_ego_progress, raw_progress
from navsafe.pdms.states import BoxPoint, State
from navsafe.pdms.ttc import time_to_collision


@dataclass(frozen=True, eq=False)
class MetricArrays:
    """Per-rollout metrics before EP normalisation, each ``(N,)`` (areas ``(N, T, 3)``)."""

    no_at_fault_collisions: np.ndarray
    drivable_area_compliance: np.ndarray
    driving_direction_compliance: np.ndarray
    time_to_collision_within_bound: np.ndarray
    comfort: np.ndarray
    progress_raw_m: np.ndarray
    collision_time_idx: np.ndarray
    ttc_time_idx: np.ndarray
    areas: np.ndarray

    @property
    def multiplier(self) -> np.ndarray:
        """NC * DAC."""
        return self.no_at_fault_collisions * self.drivable_area_compliance


def score_states(states: np.ndarray, observation: Observation, map_context: MapContext,
                 config: PDMSConfig = DEFAULT_CONFIG,
                 heading_trig: tuple[np.ndarray, np.ndarray] | None = None) -> MetricArrays:
    """All metrics of ``(N, T, len(State))`` simulated rollouts (global frame, rear axle).

    ``heading_trig``: optional ``(cos, sin)`` of the headings, each ``(N, T)``, as
    :func:`~navsafe.pdms.simulation.simulate_with_trig` returns them.
    """
    if states.ndim != 3 or states.shape[-1] != len(State):
        raise NavsafeError(f"states must have shape (N, T, {len(State)}), got {states.shape}")
    footprint = ego_footprint(states, config, heading_trig)
    coords = footprint.coords
    areas = ego_areas(coords, map_context)
    # footprints as parallelograms and their envelopes in the ego frame, shared by NC and TTC
    quads = coords[:, :, : BoxPoint.CENTER]
    table = rectangle_table(footprint.boxes)
    envelopes = ego_frame(states).table_envelopes(table, quads)
    nc, collision_time = no_at_fault_collisions(states, coords, areas, observation, config, envelopes, table)
    dac = drivable_area_compliance(areas)
    ddc = driving_direction_compliance(coords, areas, config)
    ttc, ttc_time = time_to_collision(states, coords, areas, observation, map_context, config, envelopes, table,
                                      (footprint.cos, footprint.sin))
    return MetricArrays(
        no_at_fault_collisions=nc,
        drivable_area_compliance=dac,
        driving_direction_compliance=ddc,
        time_to_collision_within_bound=ttc,
        comfort=comfort(states, config),
        progress_raw_m=raw_progress(coords, map_context),
        collision_time_idx=collision_time,
        ttc_time_idx=ttc_time,
        areas=areas,
    )


def aggregate(metrics: MetricArrays, config: PDMSConfig = DEFAULT_CONFIG) -> dict[str, np.ndarray]:
    """NAVSIM's numbers for rows 1.. of the batch, each paired with row 0 (the reference).

    Returns a dict of ``(N - 1,)`` arrays keyed by the PDMResults names plus ``progress_raw_m``.
    """
    mult = metrics.multiplier
    masked = metrics.progress_raw_m * mult
    ep = pairwise_ego_progress(float(masked[0]), masked[1:], mult[1:], config)
    w_ep, w_ttc, w_c, w_ddc = config.weights
    weighted = np.stack([ep, metrics.time_to_collision_within_bound[1:], metrics.comfort[1:],
                         metrics.driving_direction_compliance[1:]])
    weights = np.array([w_ep, w_ttc, w_c, w_ddc], dtype=np.float64)
    weighted_score = (weighted * weights[:, None]).sum(axis=0) / weights.sum()
    multiplicative = np.stack([metrics.no_at_fault_collisions[1:], metrics.drivable_area_compliance[1:]]).prod(axis=0)
    return {
        "no_at_fault_collisions": metrics.no_at_fault_collisions[1:],
        "drivable_area_compliance": metrics.drivable_area_compliance[1:],
        "ego_progress": ep,
        "time_to_collision_within_bound": metrics.time_to_collision_within_bound[1:],
        "comfort": metrics.comfort[1:],
        "driving_direction_compliance": metrics.driving_direction_compliance[1:],
        "score": multiplicative * weighted_score,
        "progress_raw_m": metrics.progress_raw_m[1:],
    }
