"""filters: microseconds per predict + update, fmulink's filters against filterpy 2.0, side by side.

Same model (the two-link arm, ``estimators.arm``: Euler at 1 ms, nominal parameters, z = [q1, q2])
and the same data (the ``two_link`` FMU's measured joints over the shipped scenario). Both sides
get the same model functions; filterpy's EKF is given the same central-difference Jacobian
(``Model.jacobian_f``) as ours. filterpy 2.0's CKF needs its mean flat for predict but leaves it a
column, and then needs a column measurement: the loop gives it exactly that. fmulink's filters also
run batched (B = 20, 200 independent filters
in one state); their time per step per filter is the batch's time / B.

Ratios (time per step per filter, ours / filterpy's): ``ekf_vs_filterpy`` (target <= 0.5),
``ukf_vs_filterpy``, ``ckf_vs_filterpy`` (target <= 0.3), ``batch200_vs_filterpy_ekf``
(our batched EKF at B = 200 against filterpy's EKF, target <= 0.05). Also reported, not targets:
``ekf_vs_filterpy_one_model_call`` (below) and ``compiled_arm_ekf_vs_filterpy``, the same EKF run by the compiled arm kernel of
``estimators.compiled`` (model and filter in C; the one the tuning uses).

Where the EKF's time goes: both sides evaluate the same Python arm model, about 19 us a call on one
state and 30 us on nine. Ours calls it once per step (x and its 2n central-difference points stacked,
``Model.central_values_f``); filterpy's EKF, as its users drive it, calls it twice (``predict_x``, then
the Jacobian). Our step's algebra is two compiled calls (``estimators.ekf_algebra``), a few
microseconds against filterpy's ~21 us of numpy. So the ratio has two sources; the second alone is
reported (not a target) as ``ekf_vs_filterpy_one_model_call``: filterpy given the same single
stacked model call (``Model.value_and_jacobian_f``, its value cached for ``predict_x``). The batched
filters and the compiled kernel are the fast paths.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

DT = 1e-3


def data(steps: int):
    from bridge import scenario as sc
    from cosim.observers import MemoryRecorder
    from cosim.run import build_master, checked_plants

    s = sc.load("two_link").with_simulation(stop_ns=steps * 1_000_000)
    with checked_plants(s) as plants:
        rec = MemoryRecorder()
        build_master(s, plants).run([rec])
        r = rec.result()
    z = np.stack([r["q1_meas"], r["q2_meas"]], axis=-1)[1:]
    u = np.array([s.plants[0].start_values["tau1"], s.plants[0].start_values["tau2"]])
    return z, u


def model():
    from estimators.arm import two_link_model

    return two_link_model(DT, Q=1e-5 * np.diag([1e-3, 1.0, 1e-3, 1.0]), R=1e-5 * np.eye(2))


def ours(name: str, z: np.ndarray, u: np.ndarray, batch: int | None) -> float:
    from estimators import CKF, EKF, SRCKF, UKF, AdaptiveCKF, Gaussian

    m = model()
    f = {"ekf": EKF, "ukf": lambda mm: UKF(mm, alpha=1.0, beta=2.0, kappa=0.0), "ckf": CKF, "srckf": SRCKF,
         "ackf": AdaptiveCKF}[name](m)
    shape = () if batch is None else (batch,)
    s = Gaussian(np.zeros(shape + (4,)), np.broadcast_to(np.eye(4) * 1e-3, shape + (4, 4)).copy())
    zz = z if batch is None else np.broadcast_to(z[:, None, :], (len(z), batch, 2))
    uu = u if batch is None else np.broadcast_to(u, (batch, 2))
    t0 = time.perf_counter()
    for k in range(len(z)):
        s, _ = f.update(f.predict(s, uu), zz[k])
    return (time.perf_counter() - t0) / len(z) / (batch or 1)


def compiled_ekf(z: np.ndarray, u: np.ndarray) -> float:
    """The same EKF as ``ours_ekf`` in the compiled arm kernel (``estimators.compiled``), one filter:
    the model and the filter in C, for users who need one fast arm filter (not the Python protocol)."""
    from estimators.compiled import ArmRun, ekf_arm_mse

    m = model()
    T = len(z) - 1
    run = ArmRun(tau=np.broadcast_to(u, (T, 2)).copy(), z=z, truth=np.zeros_like(z), dt=DT)
    q, r = np.diag(m.Q)[None], np.diag(m.R)[None]
    t0 = time.perf_counter()
    ekf_arm_mse(run, q, r, np.eye(4) * 1e-3, threads=1)
    return (time.perf_counter() - t0) / len(z)


def filterpy_(name: str, z: np.ndarray, u: np.ndarray) -> float:
    from filterpy.kalman import CubatureKalmanFilter, ExtendedKalmanFilter, MerweScaledSigmaPoints
    from filterpy.kalman import UnscentedKalmanFilter

    from estimators.arm import H_ARM

    m = model()
    Q, R = m.Q, m.R
    H = H_ARM  # z = [q1, q2]
    hx = lambda x: H @ x  # noqa: E731
    fx = lambda x, dt: m.fx(x, u, dt)  # noqa: E731
    if name in ("ekf", "ekf_one_model_call"):
        one_call = name == "ekf_one_model_call"

        class EKF(ExtendedKalmanFilter):
            def predict_x(self, uu=0):
                self.x = (self.fx_value if one_call else m.fx(self.x[:, 0], u, DT))[:, None]

        f = EKF(4, 2)
        f.x, f.P, f.Q, f.R = np.zeros((4, 1)), np.eye(4) * 1e-3, Q, R
        t0 = time.perf_counter()
        for k in range(len(z)):
            if one_call:  # the model once, on x and the central-difference points stacked, as ours does
                f.fx_value, f.F = m.value_and_jacobian_f(f.x[:, 0], u)
            else:
                f.F = m.jacobian_f(f.x[:, 0], u)
            f.predict()
            f.update(z[k][:, None], lambda x: H, lambda x: H @ x)
        return (time.perf_counter() - t0) / len(z)
    if name == "ukf":
        f = UnscentedKalmanFilter(4, 2, DT, hx, fx, MerweScaledSigmaPoints(4, alpha=1.0, beta=2.0, kappa=0.0))
    else:
        f = CubatureKalmanFilter(4, 2, DT, hx, fx)
    f.x, f.P, f.Q, f.R = np.zeros(4), np.eye(4) * 1e-3, Q, R
    # filterpy 2.0's CKF: predict needs x flat but returns it as a (4, 1) column, and update then needs
    # a column z; so the loop passes z as a column and flattens x after each update
    ckf = name == "ckf"
    zs = z[:, :, None] if ckf else z
    t0 = time.perf_counter()
    for k in range(len(z)):
        f.predict()
        f.update(zs[k])
        if ckf:
            f.x = f.x.ravel()
    return (time.perf_counter() - t0) / len(z)


def run(rounds: int = 5, steps: int = 1000) -> dict:
    z, u = data(steps)
    cases = [(f"ours_{n}", lambda n=n: ours(n, z, u, None)) for n in ("ekf", "ukf", "ckf", "srckf", "ackf")]
    cases += [(f"ours_{n}_b{b}", lambda n=n, b=b: ours(n, z, u, b)) for n in ("ekf", "ckf") for b in (20, 200)]
    cases += [("ours_ekf_compiled_arm", lambda: compiled_ekf(z, u))]
    cases += [(f"filterpy_{n}", lambda n=n: filterpy_(n, z, u)) for n in ("ekf", "ekf_one_model_call", "ukf", "ckf")]
    for _, fn in cases:  # warm up
        fn()
    times: dict[str, list[float]] = {k: [] for k, _ in cases}
    for _ in range(rounds):
        for k, fn in cases:
            times[k].append(fn())
    us = {k: statistics.median(v) * 1e6 for k, v in times.items()}
    return {
        "bench": "filters",
        "ratios": {"ekf_vs_filterpy": us["ours_ekf"] / us["filterpy_ekf"],
                   "ukf_vs_filterpy": us["ours_ukf"] / us["filterpy_ukf"],
                   "ckf_vs_filterpy": us["ours_ckf"] / us["filterpy_ckf"],
                   "batch200_vs_filterpy_ekf": us["ours_ekf_b200"] / us["filterpy_ekf"],
                   "ekf_vs_filterpy_one_model_call": us["ours_ekf"] / us["filterpy_ekf_one_model_call"],
                   "compiled_arm_ekf_vs_filterpy": us["ours_ekf_compiled_arm"] / us["filterpy_ekf"]},
        "targets": {"ekf_vs_filterpy": "<= 0.5", "ckf_vs_filterpy": "<= 0.3", "batch200_vs_filterpy_ekf": "<= 0.05"},
        "us_per_step": us, "rounds": rounds, "steps": steps,
    }


def table(r: dict) -> str:
    lines = [f"filters: two-link arm, {r['steps']} predict+update x {r['rounds']} rounds (median us per step per filter)"]
    for k, v in r["us_per_step"].items():
        lines.append(f"  {k:<24}{v:>10.2f}")
    for k, v in r["ratios"].items():
        t = r["targets"].get(k)
        lines.append(f"  {k:<24}{v:>10.3f}  {'target ' + t if t else ''}")
    return "\n".join(lines)
