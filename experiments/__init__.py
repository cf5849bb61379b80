"""The papers' experiments, one module per ``fmulink reproduce`` name (above every other layer).

- ``ckf``: paper A's A1: CKF, SR-CKF, adaptive CKF open loop, and CKF3 (adaptive CKF + multistep
  predictive control) in closed loop.
- ``robot``: paper B's experiment B: FL, FL + SMC, FL + SMC + fuzzy gain with an EKF on the arm.
- ``uav``: paper A's A2-A4: the UAV on three indoor maps with a CKF and the air-velocity guidance.
- ``pso``: paper B's noise tuning: Tables 1, 3 and 4 (``reproduce pso``) and ``fmulink tune`` of the arm.
- ``autotune``: paper B's PSO / GA over an autopilot's parameters, judged by seeded firmware flights
  (``fmulink tune FLIGHT --param ...``).
- ``robustness``: 10^6-step covariance checks of every filter on FMU data.

May import: every layer up to the bridge.
"""
