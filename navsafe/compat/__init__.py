"""NAVSIM and nuplan names, so that an agent file written for NAVSIM v1.1 runs here with only its
import prefixes changed: ``navsim.X`` becomes ``navsafe.compat.navsim.X`` and ``nuplan.X``
becomes ``navsafe.compat.nuplan.X``, same module paths below the prefix (docs/agents.md).

What is here (NAVSIM v1.1's public agent interface, written from its documented API):

* ``navsim.common.dataclasses``: ``AgentInput``, ``EgoStatus`` (``ego_pose``, ``ego_velocity``,
  ``ego_acceleration``, ``driving_command``), ``Camera``, ``Cameras`` (``cam_f0`` ...), ``Lidar``
  (``lidar_pc``), ``Trajectory(poses, trajectory_sampling)``, ``SensorConfig``
  (``build_all_sensors``, ``build_no_sensors``), ``Scene``;
* ``navsim.common.enums``: ``BoundingBoxIndex``, ``LidarIndex``, ``StateSE2Index``;
* ``navsim.agents.abstract_agent``: ``AbstractAgent`` (a ``torch.nn.Module``), with NAVSIM's
  default ``compute_trajectory`` (feature builders, a batch of one, ``forward(...)["trajectory"]``);
* ``navsim.planning.training.abstract_feature_target_builder``: ``AbstractFeatureBuilder``,
  ``AbstractTargetBuilder``;
* ``nuplan.planning.simulation.trajectory.trajectory_sampling``: ``TrajectorySampling``
  (``num_poses``, ``time_horizon``, ``interval_length``);
* ``nuplan.common.actor_state.state_representation``: ``StateSE2``.

navsafe's own classes carry the NAVSIM names as aliases, so an object built here is the one
navsafe's runner validates and scores.
"""
