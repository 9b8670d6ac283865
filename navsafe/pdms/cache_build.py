"""Building one token's metric cache (NAVSIM's ``MetricCacheProcessor.compute_metric_cache``)."""

from __future__ import annotations

import numpy as np

from navsafe import __version__
from navsafe.data.scene import Scene
from navsafe.pdms.config import DEFAULT_CONFIG, PDMSConfig
from navsafe.pdms.gt_tracks import interpolate_gt_tracks
from navsafe.pdms.metric_cache import MetricCache, MetricCacheError, cache_config_hash
from navsafe.pdms.pdm_closed import (
    DEFAULT_PDM_CLOSED,
    PDMClosedConfig,
    PDMClosedResult,
    initial_ego_state,
    run_pdm_closed,
)


def build_metric_cache(
    scene: Scene,
    config: PDMSConfig = DEFAULT_CONFIG,
    pdm: PDMClosedConfig = DEFAULT_PDM_CLOSED,
    pdm_result: PDMClosedResult | None = None,
) -> MetricCache:
    """The metric cache of ``scene``'s current frame (needs ``scene.map_api`` and 10 future frames).

    Raises:
        MetricCacheError: the cache cannot be built (the message says why: route not in the map,
            empty route, missing future frames or annotations, no map).
    """
    from navsafe.pdms.route import RouteError

    try:
        result = pdm_result if pdm_result is not None else run_pdm_closed(scene, pdm, config, v2=True)
    except RouteError as exc:
        raise MetricCacheError(f"scene {scene.token}: PDM-Closed failed: {exc}") from None
    tracks = interpolate_gt_tracks(scene)
    frame = scene.current_frame
    epdms = _epdms_inputs(scene, frame, result)
    info = {
        "navsafe_version": __version__,
        "config_hash": cache_config_hash(config, pdm),
        "pdm_closed": {
            "starting_lane_id": result.starting_lane_id,
            "speed_limit_mps": result.speed_limit_mps,
            "centerline_lane_ids": list(result.centerline_lane_ids),
            "best_proposal": result.best,
            "proposal_scores": [float(v) for v in result.scores],
            "collided_tokens": list(result.collided_tokens),
            "logged_route_roadblock_ids": list(frame.roadblock_ids),
        },
    }
    cache = MetricCache(
        token=scene.token,
        log_name=scene.metadata.log_name,
        map_name=scene.metadata.map_name,
        timestamp_us=int(frame.timestamp_us),
        initial_state=initial_ego_state(frame),
        trajectory_poses=result.poses,
        trajectory_times_us=result.times_us,
        track_ids=tracks.track_ids,
        track_types=tracks.track_types,
        track_present=tracks.present,
        track_centers_xy=tracks.centers_xy,
        track_headings_rad=tracks.headings_rad,
        track_velocities_mps=tracks.velocities_mps,
        track_lengths_m=tracks.lengths_m,
        track_widths_m=tracks.widths_m,
        track_heights_m=tracks.heights_m,
        map_polygon_ids=result.drivable.ids,
        map_polygon_types=tuple(t.name for t in result.drivable.types),
        map_polygons=result.drivable.polygons,
        route_lane_ids=result.route_lane_ids,
        route_roadblock_ids=result.route_roadblock_ids,
        centerline=result.centerline,
        info=info,
        epdms=epdms,
    )
    return _with_human_subscores(cache, config)


def _with_human_subscores(cache: MetricCache, config: PDMSConfig) -> MetricCache:
    """The cache with the logged human's v2 subscores stored (they depend on the token alone; every EPDMS
    evaluation of it would otherwise simulate and score the human again)."""
    import dataclasses

    from navsafe.data.two_stage import is_synthetic_token
    from navsafe.pdms.epdms import DEFAULT_EPDMS, SUBSCORES, EPDMSContext, compute_human_metrics

    if cache.epdms is None or is_synthetic_token(cache.token):  # no human filter on a synthetic scene
        return cache
    human = compute_human_metrics(EPDMSContext.from_cache(cache, config), DEFAULT_EPDMS)
    inputs = dataclasses.replace(cache.epdms, human_subscores=np.array([human[k] for k in SUBSCORES]),
                                 human_config_hash=DEFAULT_EPDMS.human_metrics_hash())
    return dataclasses.replace(cache, epdms=inputs)


def _epdms_inputs(scene: Scene, frame, result: PDMClosedResult):
    """NAVSIM v2's additions (:func:`~navsafe.pdms.epdms_inputs.build_epdms_inputs`); the red lights
    come from the lanes of the logged route's roadblocks, as v2's ``_load_route_dicts`` loads them."""
    from navsafe.pdms.epdms_inputs import build_epdms_inputs
    from navsafe.pdms.route import RouteError, load_route

    try:
        route = load_route(scene.map_api, frame.roadblock_ids)
    except RouteError as exc:
        raise MetricCacheError(f"scene {scene.token}: the logged route: {exc}") from None
    if result.v2_poses is None:  # a result of run_pdm_closed(v2=False): v2's plan may be another proposal
        raise MetricCacheError(f"scene {scene.token}: the PDM-Closed result lacks NAVSIM v2's choice "
                               "(run_pdm_closed(..., v2=True))")
    plan = result.v2_poses
    return build_epdms_inputs(scene, {lane.id: lane.polygon for lane in route.lanes}, plan)
