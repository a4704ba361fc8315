"""docs/field.md's split-link deployment on one host, with emulated modems: does a dive at 80 bps work?

    python benchmarks/field_rehearsal.py [--preset whoi-fsk0] [--driver micromodem] [--steps 250] [--out DIR]

Starts what the field guide's steps 0-5 start, on one host and in wall time (the emulated modems keep the
water's real time): ``corobot modem-water`` (two emulated modems on pseudo-terminals joined by the channel
model), the vehicle with ``--wait-for-start --link-preset``, the simulator as its autopilot and camera
(MAVLink, signed), the station with an oracle operator and ``--link-preset``, both ``corobot link --side``
halves on the modems' ptys, all with the mission key; then ``corobot command ... start``, as step 5 types it.
The command lines are ``corobot rehearse``'s (:func:`sim.rehearsal.rehearse.commands`) with its relay replaced
by the split link.

Printed: whether the START was acknowledged and how long it took (the command's own exit status and line),
how many STARTs the vehicle received, then the mission's label requests sent, labels applied onboard, and
each label's round trip (request sent -> label applied, mission seconds, from the vehicle's records), and
the link halves' final stats (transmissions, what is still queued). Issue 18's target at whoi-fsk0: the
start acknowledged the first time and at least 3 labels applied in 250 steps. About 250 x 2 s of mission
plus a minute or two of start-up: run it on an otherwise idle machine, or say it was not.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def corobot(*argv: str) -> list[str]:
    return [sys.executable, "-m", "corobot", *argv]


def read_jsonl(path: Path) -> list[dict]:
    try:
        return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    except OSError:
        return []


def modem_ptys(proc: subprocess.Popen, timeout_s: float = 30.0) -> tuple[str, str]:
    """The (vehicle, topside) pty paths ``corobot modem-water`` prints."""
    found: dict[str, str] = {}
    deadline = time.monotonic() + timeout_s
    assert proc.stdout is not None
    while len(found) < 2 and time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        m = re.search(r"(vehicle|topside) modem: (\S+)", line)
        if m:
            found[m.group(1)] = m.group(2)
    if len(found) < 2:
        raise SystemExit(f"field rehearsal: modem-water printed no pty paths ({found})")
    return found["vehicle"], found["topside"]


def main() -> None:
    from corobot.sim.rehearsal import rehearse

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", default="whoi-fsk0", help="the link preset (default whoi-fsk0, the field guide's)")
    p.add_argument("--driver", default="micromodem", help="the modem driver both halves and the water emulate")
    p.add_argument("--steps", type=int, default=250, help="mission steps after the start (default 250)")
    p.add_argument("--observation", default="learned", help="the vehicle's --observation (default learned)")
    p.add_argument("--out", type=Path, help="keep every process's folder and output here (default: a temp dir)")
    args = p.parse_args()

    parser = argparse.ArgumentParser()
    rehearse.add_arguments(parser)
    r = parser.parse_args(
        ["--steps", str(args.steps), "--preset", args.preset, "--time-scale", "1", "--observation", args.observation]
    )
    r.operator = "oracle"
    with tempfile.TemporaryDirectory() as tmp:
        out = (args.out or Path(tmp) / "field").resolve()
        out.mkdir(parents=True, exist_ok=True)
        _, argvs = rehearse.prepare_mission(r, out)  # world, keys and rehearse's command lines
        relay = argvs.pop("link")
        key = relay[relay.index("--key") + 1]
        vehicle_net = relay[relay.index("--vehicle-connect") + 1]
        topside_net = relay[relay.index("--topside-connect") + 1]
        vehicle = argvs["vehicle"]
        for flag in ("--request-ack-timeout-s", "--request-timeout-s", "--final-status-timeout-s"):
            i = vehicle.index(flag)  # the field guide's vehicle takes them from --link-preset instead
            del vehicle[i : i + 2]
        vehicle += ["--wait-for-start", "--link-preset", args.preset]
        argvs["topside"] += ["--link-preset", args.preset]

        water = subprocess.Popen(
            corobot("modem-water", "--driver", args.driver, "--preset", args.preset),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        procs: dict[str, subprocess.Popen] = {}
        try:
            pty_vehicle, pty_topside = modem_ptys(water)
            for side, pty, net in (("vehicle", pty_vehicle, vehicle_net), ("topside", pty_topside, topside_net)):
                argvs[f"link-{side}"] = [
                    "link", "--side", side, "--modem", f"serial:{pty}", "--driver", args.driver,
                    "--preset", args.preset, "--mission", r.mission, "--key", key, "--connect", net,
                    "--data", str(out / f"link-{side}"), "--stats-file", str(out / f"link-{side}" / "final.json"),
                ]  # fmt: skip
            for name in ("topside", "vehicle", "sim", "link-vehicle", "link-topside"):
                procs[name] = rehearse.start(name, argvs[name], out)  # python -m corobot ARGV, output to NAME.out
            t0 = time.monotonic()
            command = subprocess.run(
                corobot(
                    "command",
                    "--mission",
                    r.mission,
                    "--key",
                    key,
                    "--connect",
                    topside_net,
                    "--preset",
                    args.preset,
                    "start",
                ),  # fmt: skip
                capture_output=True,
                text=True,
            )
            start_s = time.monotonic() - t0
            print(
                f"corobot command start: status {command.returncode} after {start_s:.0f} s: "
                f"{(command.stdout + command.stderr).strip().splitlines()[-1:] or ['(no output)']}"
            )
            vdir = out / "vehicle"
            deadline = time.monotonic() + args.steps * float(r.step_period_s) * 2 + 600
            while procs["vehicle"].poll() is None and time.monotonic() < deadline:
                time.sleep(2)
        finally:
            codes = rehearse.stop_all(procs)
            water.terminate()
            water.wait(10)
        starts = sum(1 for c in read_jsonl(vdir / "commands.jsonl") if str(c.get("command", "")).lower() == "start")
        requests = read_jsonl(vdir / "requests.jsonl")
        labels = read_jsonl(vdir / "labels.jsonl")
        sent = {q.get("image_id"): q.get("stamp_s", q.get("sent_s")) for q in requests}
        trips = sorted(
            float(lab["applied_s"]) - float(sent[lab["image_id"]])
            for lab in labels
            if lab.get("image_id") in sent and sent[lab["image_id"]] is not None and "applied_s" in lab
        )
        steps = len(read_jsonl(vdir / "observations.jsonl"))
        print(f"{args.preset}, driver {args.driver}: {steps} steps; distinct STARTs obeyed by the vehicle: {starts}")
        print(f"  label requests sent {len(requests)}, labels applied onboard {len(labels)}")
        print(f"  round trips (request -> label applied, mission s): {', '.join(f'{t:.0f}' for t in trips) or '-'}")
        for side in ("vehicle", "topside"):
            final = out / f"link-{side}" / "final.json"
            if final.exists():
                stats = json.loads(final.read_text())
                print(f"  link {side}: transmissions {stats.get('modem', {}).get('transmissions')}, "
                      f"queued at the end {stats.get('directions', {})}")  # fmt: skip
        print(f"  exit codes: {codes}")


if __name__ == "__main__":
    main()
