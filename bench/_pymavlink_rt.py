"""The anchor of `python -m bench loop`: a bare pymavlink request/response loop between two processes.

    python bench/_pymavlink_rt.py serve PORT N      answer N HIL_SENSOR requests with HIL_ACTUATOR_CONTROLS
    python bench/_pymavlink_rt.py ask PORT N        send N requests, each after the previous reply; prints JSON

Written as a pymavlink user writes it: mavutil connections, blocking recv_match.
"""

import json
import sys
import time

from pymavlink import mavutil


def serve(port: int, n: int) -> None:
    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1)
    for _ in range(n):
        req = m.recv_match(type="HIL_SENSOR", blocking=True, timeout=10)
        if req is None:
            return
        m.mav.hil_actuator_controls_send(req.time_usec, [0.5] * 16, 129, 1)


def ask(port: int, n: int) -> None:
    m = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255)
    t0 = None
    for i in range(n + 50):
        if i == 50:
            t0 = time.perf_counter()  # the first 50 warm up
        m.mav.hil_sensor_send(i, *([0.1] * 13), 0x1FFF)
        if m.recv_match(type="HIL_ACTUATOR_CONTROLS", blocking=True, timeout=10) is None:
            raise SystemExit("no reply")
    dt = time.perf_counter() - t0
    print(json.dumps({"round_trips": n, "seconds": dt, "per_s": n / dt}))


if __name__ == "__main__":
    {"serve": serve, "ask": ask}[sys.argv[1]](int(sys.argv[2]), int(sys.argv[3]))
