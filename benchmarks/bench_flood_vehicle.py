"""Memory under a flood of bad input: the vehicle process, over real Zenoh on loopback.

    python benchmarks/bench_flood_vehicle.py                 # 10^5 malformed payloads per key
    python benchmarks/bench_flood_vehicle.py --messages 20000

The vehicle and the simulator (its autopilot and camera) start from the command lines ``corobot rehearse``
builds (tests/harness/faults.py ``prepare``: mission key, MAVLink signing, learned observation), as OS
processes, without a relay or a station: the vehicle runs its mission alone (``--autostart``). Then seeded
garbage (benchmarks/bench_flood.py ``payloads``: random bytes, msgpack of the wrong shape, fake
authentication envelopes) goes to every key the vehicle subscribes to (``vehicle/in/*`` and the link's
stats) and to one nobody uses. The vehicle's RSS (VmRSS) is read after a warm-up of 5 % of the flood
and again once it is idle after it; printed: messages, RSS before / after / growth, peak (VmHWM).
"""

from __future__ import annotations

import argparse
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_flood import WARMUP_FRACTION, Target, flood, proc_status, wait_for_line, wait_idle  # noqa: E402

from tests.harness.faults import Settings, flag, prepare  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--messages", type=int, default=100_000, help="malformed payloads per key")
    p.add_argument("--seed", type=int, default=0, help="seed of the garbage")
    args = p.parse_args()
    import zenoh

    from corobot.shared import topics
    from corobot.shared.zenoh_config import session_json5

    tmp = Path(tempfile.mkdtemp(prefix="bench-flood-vehicle-"))
    settings = Settings(steps=100_000, time_scale=1.0, observation="learned", mission="flood")
    _, argvs = prepare(settings, tmp)
    mission = settings.mission
    procs: dict[str, Target] = {}
    for name in ("vehicle", "sim"):
        argv = list(argvs[name])
        if name == "vehicle" and "--wait-for-start" in argv:
            argv.remove("--wait-for-start")
        log = tmp / f"{name}.err"
        proc = subprocess.Popen(
            [sys.executable, "-m", "corobot", *argv],
            stdout=subprocess.DEVNULL,
            stderr=log.open("w"),
            stdin=subprocess.DEVNULL,
            cwd=tmp,
        )
        procs[name] = Target(name, proc, log)
    vehicle = procs["vehicle"]
    session = None
    try:
        wait_for_line(vehicle.log, r"mission (running|idle)", vehicle.proc, timeout_s=180.0)  # node.setup is done
        net = flag(argvs["vehicle"], "--listen")
        session = zenoh.open(zenoh.Config.from_json5(session_json5(connect=[net])))
        vehicle.keys = [(topics.vehicle_in(mission, k), session) for k in sorted(topics.TOPSIDE_TO_VEHICLE)]
        vehicle.keys += [(topics.link_stats(mission), session), (f"corobot/{mission}/vehicle/in/no_such_kind", session)]
        time.sleep(1.0)  # let the subscriptions propagate
        flood([vehicle], max(1, int(args.messages * WARMUP_FRACTION)), rng=random.Random(args.seed + 1))
        wait_idle([vehicle.proc.pid])
        vehicle.rss_before_mb = proc_status(vehicle.proc.pid, "VmRSS")
        vehicle.published = 0
        t0 = time.monotonic()
        flood([vehicle], args.messages, rng=random.Random(args.seed))
        flood_s = time.monotonic() - t0
        wait_idle([vehicle.proc.pid])
        vehicle.rss_after_mb = proc_status(vehicle.proc.pid, "VmRSS")
        vehicle.peak_mb = proc_status(vehicle.proc.pid, "VmHWM")
    finally:
        if session is not None:
            session.close()
        for t in procs.values():
            if t.proc.poll() is None:
                t.proc.send_signal(signal.SIGINT)
        for t in procs.values():
            try:
                t.exit_code = t.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                t.proc.kill()
                t.exit_code = t.proc.wait()
    print(
        f"flood: {args.messages} malformed payloads per key ({len(vehicle.keys)} keys), seed {args.seed}, vehicle "
        f"keyed and learned; published in {flood_s:.1f} s; logs in {tmp}"
    )
    print(
        f"vehicle: {vehicle.published} messages; RSS before {vehicle.rss_before_mb:.1f} MB, after "
        f"{vehicle.rss_after_mb:.1f} MB ({vehicle.growth_pct:+.1f}%), peak {vehicle.peak_mb:.1f} MB, exit "
        f"{vehicle.exit_code}"
    )
    return 0 if abs(vehicle.growth_pct) <= 10.0 else 1


if __name__ == "__main__":
    sys.exit(main())
