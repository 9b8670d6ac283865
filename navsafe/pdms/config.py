"""Every PDMS constant in one frozen dataclass, with where NAVSIM v1.1 / nuplan-devkit v1.2 defines it.

Paths are relative to ``navsim/planning/simulation/planner/pdm_planner/`` of NAVSIM v1.1 (commit
``0811876``) unless marked ``nuplan:`` (nuplan-devkit v1.2). The defaults are the published values;
``PDMSConfig().config_hash()`` goes into every run manifest.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field

from navsafe.errors import NavsafeError

#: nuplan's AGENT_TYPES (common/actor_state/tracked_objects_types.py): the tracked objects that
#: move by themselves; a collision with one costs NC 0, with anything else 0.5. The one list.
AGENT_TYPES: tuple[str, ...] = ("vehicle", "pedestrian", "bicycle", "ego")


@dataclass(frozen=True)
class PDMSConfig:
    """NAVSIM v1.1 PDM-Score constants (weights, thresholds, tracker gains, vehicle)."""

    # --- sampling: config/pdm_scoring/default_run_pdm_score.yaml (proposal_sampling 40 x 0.1 s)
    num_poses: int = 40
    interval_s: float = 0.1
    # --- observation: metric_caching (51 occupancy maps, 0..5 s at 0.1 s)
    num_observation_steps: int = 51

    # --- aggregation weights: scoring/pdm_scorer.py PDMScorerConfig
    progress_weight: float = 5.0
    ttc_weight: float = 5.0
    comfortable_weight: float = 2.0
    driving_direction_weight: float = 0.0

    # --- thresholds: scoring/pdm_scorer.py PDMScorerConfig
    driving_direction_horizon_s: float = 1.0
    driving_direction_compliance_threshold_m: float = 2.0
    driving_direction_violation_threshold_m: float = 6.0
    ttc_stopped_speed_threshold_mps: float = 5e-3
    progress_distance_threshold_m: float = 5.0
    # scoring/pdm_scorer.py _calculate_ttc: future_time_idcs = np.arange(0, 10, 3)
    ttc_future_steps: tuple[int, ...] = (0, 3, 6, 9)

    # --- collision classification: scoring/pdm_scorer_utils.py get_collision_type (ego stopped)
    collision_ego_stopped_speed_threshold_mps: float = 5e-2
    # nuplan: planning/simulation/observation/idm/utils.py is_track_stopped (default 5e-02)
    collision_track_stopped_speed_threshold_mps: float = 5e-2
    # nuplan: idm/utils.py is_agent_behind / is_agent_ahead default angle tolerances [deg]
    behind_angle_tolerance_deg: float = 150.0
    ahead_angle_tolerance_deg: float = 30.0
    # scoring/pdm_scorer.py _calculate_no_at_fault_collision: 0.0 for AGENT_TYPES, else 0.5
    at_fault_agent_penalty: float = 0.0
    at_fault_static_penalty: float = 0.5
    # nuplan: common/actor_state/tracked_objects_types.py AGENT_TYPES
    agent_types: tuple[str, ...] = AGENT_TYPES

    # --- comfort: scoring/pdm_comfort_metrics.py (module constants and default windows)
    max_abs_mag_jerk_mps3: float = 8.37
    max_abs_lat_accel_mps2: float = 4.89
    max_lon_accel_mps2: float = 2.40
    min_lon_accel_mps2: float = -4.05
    max_abs_yaw_accel_radps2: float = 1.93
    max_abs_lon_jerk_mps3: float = 4.13
    max_abs_yaw_rate_radps: float = 0.95
    comfort_decimals: int = 8
    # _extract_ego_acceleration default window (used inside the jerk metrics) and poly order
    comfort_accel_presmooth_window: int = 8
    comfort_poly_order: int = 2
    # _approximate_derivatives default window (the yaw metrics never pass theirs down)
    comfort_yaw_window: int = 5
    comfort_yaw_accel_poly_order: int = 3

    # --- LQR tracker: simulation/batch_lqr.py BatchLQRTracker.__init__ defaults
    q_longitudinal: float = 10.0
    r_longitudinal: float = 1.0
    q_lateral: tuple[float, float, float] = (1.0, 10.0, 0.0)
    r_lateral: float = 1.0
    tracking_horizon: int = 10
    jerk_penalty: float = 1e-4
    curvature_rate_penalty: float = 1e-2
    stopping_proportional_gain: float = 0.5
    stopping_velocity_mps: float = 0.2
    # simulation/batch_lqr_utils.py INITIAL_CURVATURE_PENALTY
    initial_curvature_penalty: float = 1e-10

    # --- kinematic bicycle: simulation/batch_kinematic_bicycle.py BatchKinematicBicycleModel.__init__
    max_steering_angle_rad: float = math.pi / 3
    accel_time_constant_s: float = 0.2
    steering_angle_time_constant_s: float = 0.05

    # --- ego vehicle: nuplan: common/actor_state/vehicle_parameters.py get_pacifica_parameters
    vehicle_width_m: float = 1.1485 * 2.0
    vehicle_front_length_m: float = 4.049
    vehicle_rear_length_m: float = 1.127
    vehicle_wheel_base_m: float = 3.089
    vehicle_cog_position_from_rear_axle_m: float = 1.67
    vehicle_height_m: float = 1.777

    # --- PDM-Closed's IDM leader rows: proposal/pdm_generator.py _update_leading_agents fills ONE
    # leading-agent array per path and step and reuses it across the proposals, so fields a proposal
    # does not write keep an earlier proposal's values (navsafe.pdms.idm.leading_rows). False is
    # NAVSIM; True gives each proposal a fresh zero row (the corrected behaviour).
    fresh_leading_agent_row_per_proposal: bool = False

    # --- metric cache: planning/metric_caching (drivable map queried +-100 m around the ego centre)
    map_radius_m: float = 100.0

    # free-form note stored with the hash (e.g. "navsim v1.1")
    version_note: str = field(default="navsim v1.1 (0811876) / nuplan-devkit v1.2")

    def __post_init__(self) -> None:
        if self.num_poses < 2:
            raise NavsafeError(f"num_poses must be >= 2, got {self.num_poses}")
        if self.interval_s <= 0:
            raise NavsafeError(f"interval_s must be positive, got {self.interval_s}")
        if self.tracking_horizon < 2:
            raise NavsafeError(f"tracking_horizon must be > 1, got {self.tracking_horizon}")
        if self.num_observation_steps < self.num_poses + 1 + max(self.ttc_future_steps):
            raise NavsafeError(
                "num_observation_steps must cover num_poses + max(ttc_future_steps) + 1 "
                f"({self.num_poses + 1 + max(self.ttc_future_steps)}), got {self.num_observation_steps}"
            )

    # ---- derived vehicle geometry (nuplan VehicleParameters properties, same arithmetic)
    @property
    def vehicle_length_m(self) -> float:
        return self.vehicle_front_length_m + self.vehicle_rear_length_m

    @property
    def half_length_m(self) -> float:
        return self.vehicle_length_m / 2.0

    @property
    def half_width_m(self) -> float:
        return self.vehicle_width_m / 2.0

    @property
    def rear_axle_to_center_m(self) -> float:
        return self.half_length_m - self.vehicle_rear_length_m

    @property
    def horizon_s(self) -> float:
        return self.num_poses * self.interval_s

    @property
    def weights(self) -> tuple[float, float, float, float]:
        """(EP, TTC, C, DDC) weights in NAVSIM's WeightedMetricIndex order."""
        return (self.progress_weight, self.ttc_weight, self.comfortable_weight, self.driving_direction_weight)

    def config_hash(self) -> str:
        """A short, stable hash of every constant (for run manifests)."""
        payload = json.dumps(asdict(self), sort_keys=True, default=repr)
        return hashlib.sha256(payload.encode()).hexdigest()[:16]


DEFAULT_CONFIG = PDMSConfig()


def config_hash(config: PDMSConfig | None = None) -> str:
    """``config.config_hash()`` of the given (default: published) configuration."""
    return (config or DEFAULT_CONFIG).config_hash()
