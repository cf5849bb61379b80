"""Controllers: callables of (time, estimate, reference) returning a saturated command, with reset().

Available now: ``waypoints.WaypointMission`` (sequences position setpoints through waypoints, for a
vehicle whose own position loop flies them), ``pd.JointPD`` (a joint-space PD with torque limits),
``robot`` (feedback linearization, sliding mode, fuzzy switching gain for the arm; paper B eq. 2-9)
and ``experiment_b`` (``fmulink reproduce robot``). Multistep predictive control and the UAV
guidance law of paper A are still to come with the controllers issue.
"""
