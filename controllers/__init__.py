"""Controllers: callables of (time, estimate, reference) returning a saturated command, with reset().

Available now: ``waypoints.WaypointMission`` (sequences position setpoints through waypoints, for a
vehicle whose own position loop flies them), ``pd.JointPD`` (a joint-space PD with torque limits),
``robot`` (feedback linearization, sliding mode, fuzzy switching gain for the arm; paper B eq. 2-9)
and ``experiment_b`` (``fmulink reproduce robot``), ``predictive`` (multistep chance-constrained
predictive control; paper A eq. 24-28) and ``experiment_a1`` (its closed loop, CKF3, in ``fmulink
reproduce ckf``), ``guidance`` and ``experiment_uav`` (``fmulink reproduce uav``).
"""
