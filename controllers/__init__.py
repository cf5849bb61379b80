"""Controllers: callables of (time, estimate, reference) returning a saturated command, with reset().

Available now: ``waypoints.WaypointMission`` (sequences position setpoints through waypoints, for a
vehicle whose own position loop flies them) and ``pd.JointPD`` (a joint-space PD with torque limits).
Feedback linearization + sliding mode + fuzzy gain, multistep predictive control and the UAV
guidance law of the papers arrive with the controllers issue.
"""
