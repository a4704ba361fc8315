"""How long the vehicle's MAVLink adapter takes from connect to armed in the wanted mode, per autopilot.

    python benchmarks/bench_autopilot_setup.py [--runs N]

One line per target: the simulator claiming each ArduPilot vehicle (`corobot sim --frame sub|rover|copter`,
its server in a thread at real time, loopback UDP) in guided and in mission mode, and MAVSDK's server-side
autopilot (C++ MAVSDK in its own process, PX4 modes) in mission mode, plus how long the adapter takes to
refuse MAVSDK in guided mode (it rejects Hold). Wall seconds from ``MavlinkVehicle.setup()`` being called
(the autopilot already sending heartbeats, 1 Hz, so up to 1 s passes before one is heard) to its return,
and from the first heartbeat heard to the return; median and max over N runs (default 3).
What it is made of: the first heartbeat (1 Hz), AUTOPILOT_VERSION and HOME_POSITION requests, then one
DO_SET_MODE and one arming command, each answered at once, with a 1 s pause after an accepted command
(``command_timeout_s``) before the next reconciliation.
"""

from __future__ import annotations

import argparse
import logging
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "integration"))

from test_foreign_autopilot import MavsdkAutopilot, free_port  # noqa: E402  (the MAVSDK autopilot process)

from corobot.shared.clock import MonotonicClock  # noqa: E402
from corobot.shared.errors import FaultError  # noqa: E402
from corobot.sim.autopilot.core import AutopilotConfig  # noqa: E402
from corobot.sim.autopilot.server import SimServer, SimServerConfig  # noqa: E402
from corobot.vehicle.mavlink_adapter import MavlinkConfig, MavlinkVehicle  # noqa: E402


def time_setup(port: int, **kw) -> tuple[float, float, str]:
    """(connect -> ready, first heartbeat -> ready, outcome) in wall seconds."""
    clock = MonotonicClock()
    v = MavlinkVehicle(MavlinkConfig(connection=f"udpin:127.0.0.1:{port}", setup_timeout_s=30.0, **kw), clock=clock)
    t0 = clock.now()
    try:
        v.setup()
        outcome = f"{v.state().mode}, armed"
    except FaultError as exc:
        outcome = f"refused: {str(exc)[:60]}..."
    t1 = clock.now()
    v.shutdown()
    return t1 - t0, t1 - v.core.first_heartbeat_s, outcome


def sim_target(frame: str, mode: str) -> tuple[float, float, str]:
    port = free_port()
    server = SimServer(
        SimServerConfig(endpoints=(f"udpout:127.0.0.1:{port}",), time_scale=1.0, autopilot=AutopilotConfig(frame=frame))
    )
    server.setup()
    stop = threading.Event()
    thread = threading.Thread(target=server.run, args=(stop,), daemon=True)
    thread.start()
    try:
        time.sleep(1.2)  # the autopilot is up and sending heartbeats before we connect, as on a vehicle
        return time_setup(port, mode=mode)
    finally:
        stop.set()
        thread.join(5)
        server.shutdown()


def mavsdk_target(mode: str, start_mode: str) -> tuple[float, float, str]:
    with tempfile.TemporaryDirectory() as tmp:
        ap = MavsdkAutopilot(Path(tmp), start_mode=start_mode, seconds=40.0)
        try:
            time.sleep(1.2)
            return time_setup(ap.port, mode=mode, autopilot="px4")
        finally:
            ap.close()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=3, help="runs per target (default 3)")
    runs = p.parse_args().runs
    logging.basicConfig(level=logging.CRITICAL)  # the refusals are the figure here, not log lines
    targets = [
        (f"sim --frame {frame}, {mode}", lambda f=frame, m=mode: sim_target(f, m))
        for frame in ("sub", "rover", "copter")
        for mode in ("guided", "mission")
    ]
    targets += [
        ("MAVSDK autopilot (PX4 modes), mission", lambda: mavsdk_target("mission", "HOLD")),
        ("MAVSDK autopilot (PX4 modes), guided", lambda: mavsdk_target("guided", "-")),
    ]
    print(
        f"adapter setup, wall s, median (max) of {runs} runs: connect -> armed in the wanted mode, "
        f"and from the first heartbeat heard"
    )
    for name, run in targets:
        results = [run() for _ in range(runs)]
        total, after_hb = [r[0] for r in results], [r[1] for r in results]
        print(
            f"{name:40s} {statistics.median(total):5.2f} s ({max(total):4.2f})   after heartbeat "
            f"{statistics.median(after_hb):5.2f} s ({max(after_hb):4.2f})  -> {results[-1][2]}",
            flush=True,
        )


if __name__ == "__main__":
    main()
