"""How long third-party ground software takes with `corobot sim`: MAVProxy's parameter download, MAVSDK's mission.

    python benchmarks/bench_ground_stations.py [--runs 3] [--no-before]

1. MAVProxy (``mavproxy.py --daemon``, its default settings) downloads the
   parameter table on connect: MAVFTP first, PARAM_REQUEST_LIST when MAVFTP is
   refused. Printed: wall seconds from "Detected vehicle" to "Received N
   parameters", for the simulator as it is (MAVFTP refused with a NAK), as it
   was ("before": silent on MAVFTP, through the core's ``answers_ftp`` hook, so
   MAVProxy retries until it gives up), and with MAVProxy's ``param_ftp`` off
   (the floor: PARAM_REQUEST_LIST alone). The simulator runs in this process
   (SimServer on a thread, real UDP on loopback), MAVProxy in its own.
2. MAVSDK (the ``mavsdk`` wheel's bundled mavsdk_server) flies a three-item
   mission with its Mission plugin on ``corobot sim --frame copter`` (its own
   process, time scale 1): wall seconds for start_mission() to be acknowledged
   and from start_mission() to is_mission_finished(). The legs are 6 m at the
   1.5 m/s limit, then 6 m at the item's 1.0 m/s (a DO_CHANGE_SPEED item), each
   reached within 1 m: about 9 s of straight flight plus turning, so the
   figure is mostly flight, not protocol.

Loopback on a shared 2-core machine: figures are wall time and include process
scheduling; MAVProxy's own 1 s parameter poll dominates the "after" figure.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import threading
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("MAVLINK20", "1")

from corobot.sim.autopilot.server import SimServer, SimServerConfig  # noqa: E402
from tests.integration.test_mavsdk_mission import run_client  # noqa: E402
from tests.integration.test_third_party_client import MAVProxy, free_udp_port, start_sim, stop_sim  # noqa: E402


def mavproxy_param_download_s(*, answers_ftp: bool = True, param_ftp: bool = True, timeout_s: float = 40.0) -> float:
    """Wall seconds from MAVProxy's "Detected vehicle" to "Received N parameters" (nan if it never came)."""
    port = free_udp_port()
    server = SimServer(SimServerConfig(endpoints=(f"udpout:127.0.0.1:{port}",)))
    server.core.answers_ftp = answers_ftp
    server.setup()
    stop = threading.Event()
    loop = threading.Thread(target=server.run, args=(stop,), daemon=True)
    loop.start()
    with tempfile.TemporaryDirectory(prefix="bench-mavproxy-") as tmp:
        gcs = MAVProxy(port, tmp, *([] if param_ftp else ["set param_ftp 0"]))
        try:
            seen = gcs.wait_for("Detected vehicle", 15)
            got = gcs.wait_for("Received", timeout_s) if seen is not None else None
        finally:
            gcs.stop()
            stop.set()
            loop.join(5)
            server.shutdown()
    return float("nan") if got is None else got - seen


def mavsdk_mission() -> dict:
    port = free_udp_port()
    sim = start_sim(port, "--frame", "copter", "--time-scale", "1")
    try:
        client, events = run_client(port, timeout_s=180)
    finally:
        stop_sim(sim)
    if client.returncode != 0 or "finished" not in events:
        raise SystemExit(f"MAVSDK mission failed:\n{client.stdout}\n{client.stderr[-2000:]}")
    return {"start_acked_s": events["start_acked"]["after_s"], "mission_s": events["finished"]["elapsed_s"]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=3, help="runs of each 'after' figure (median printed)")
    parser.add_argument("--no-before", action="store_true", help="skip the slow 'before' run (about 15 s)")
    args = parser.parse_args()
    after = [mavproxy_param_download_s() for _ in range(args.runs)]
    print(
        f"MAVProxy param download, MAVFTP NAKed (now):        {statistics.median(after):5.2f} s "
        f"(median of {args.runs}: {', '.join(f'{v:.2f}' for v in after)})"
    )
    if not args.no_before:
        before = mavproxy_param_download_s(answers_ftp=False)
        print(f"MAVProxy param download, MAVFTP silent (before):    {before:5.2f} s")
    print(f"MAVProxy param download, param_ftp off (floor):     {mavproxy_param_download_s(param_ftp=False):5.2f} s")
    m = mavsdk_mission()
    print(f"MAVSDK Mission.start_mission() acknowledged after:  {m['start_acked_s']:5.2f} s")
    print(
        f"MAVSDK mission, start_mission() to finished:        {m['mission_s']:5.2f} s "
        f"(--frame copter, time scale 1; 6 m at 1.5 m/s then 6 m at 1.0 m/s)"
    )
    print(json.dumps({"mavproxy_after_s": after, "mavsdk": m}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
