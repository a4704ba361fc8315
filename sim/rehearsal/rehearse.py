"""Rehearse a field test on one machine: every part its own OS process, over Zenoh and MAVLink.

``corobot rehearse`` writes the world file into a new mission folder, picks
free loopback ports, and starts four processes exactly as they would run in the
field: the simulator (autopilot + camera), the vehicle node, the link relay
(shaping everything that crosses "the water" like the chosen modem), and the
topside station with a scripted operator (or a person on the web console: its login
link is printed here). It shows the mission's progress (a bar on a terminal, a few
lines in a log),
stops everything when the vehicle is done (or on Ctrl-C), and ends with a
summary -- reward, labels each way, bytes each way, link utilisation, queue
drops and expiries -- and a plot of the path over the interest map.

By default the vehicle sees for itself (``--observation learned``): its
command line carries only the survey area, never the world file.

Secure by default: a new mission key (``mission.key``, mode 0600) authenticates
every message between vehicle and topside (``--key`` to both; ``--insecure``
runs without), and a new MAVLink 2 signing key (``mavlink-signing.key``)
signs the autopilot link (``--signing-key`` to the simulator and the vehicle;
``--no-signing`` turns it off, e.g. for a ground station without the key).

Mission folder: world.npz (prior-map.npz for learned+prior), mission.key and mavlink-signing.key, vehicle/ and
topside/ (each process's data, log and mission record mission.mcap for Foxglove and ``corobot replay``;
``--no-record`` turns it off), vehicle/mavlink.tlog (the autopilot link, for MAVLink tlog viewers),
<process>.out (its console), link-stats.json, summary.json, path.png.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from datetime import datetime
from pathlib import Path

from shared.cli_support import ensure_dir, positive_float, positive_int

# Each side's hub (it listens) starts first; the simulator last, because the vehicle's mission
# starts once it hears the autopilot, and by then the relay should be carrying its messages.
PROCESSES = ("vehicle", "topside", "link", "camera", "sim")  # camera: only with --camera-source folder


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--world", default="voronoi:1", help="world spec (voronoi:SEED, image:SEED, file:PATH) or .npz")
    p.add_argument("--preset", default="whoi-psk5",
                   help="link preset: whoi-fsk0, whoi-psk5, nanomodem, iridium-sbd, lan")
    p.add_argument("--operator", default="oracle",
                   help="the topside's operator: a scripted bot (oracle, noisy, slow, intermittent, combinable as "
                        "noisy+slow) or a person on the web console (web: its login link is printed here). A bot "
                        "that labels nothing fails the rehearsal; a person who labels nothing is reported, not an "
                        "error. 'manual' (the terminal) is refused: the topside runs without one here")
    p.add_argument("--epsilon", type=_probability, metavar="P",
                   help="noisy operator: probability of flipping an answer (topside default 0.1)")
    p.add_argument("--delay-s", type=_non_negative, metavar="MEAN",
                   help="slow operator: mean answer delay, mission seconds (topside default 30)")
    p.add_argument("--web-port", type=_port, metavar="PORT",
                   help="web operator: TCP port of the labelling console, 0 picks a free one (topside default 8080)")
    p.add_argument("--brief", metavar="TEXT",
                   help="web operator: one line on the console saying what counts as interesting")
    p.add_argument("--config", type=Path, metavar="TOML",
                   help="the topside station's TOML file (StationConfig fields: operator settings, resend "
                        "periods, ...); the flags above override it")
    p.add_argument("--no-record", action="store_true",
                   help="the vehicle and topside do not record the mission (vehicle/ and topside/mission.mcap)")
    p.add_argument("--blackout", action="append", default=[], type=_blackout, metavar="START:END",
                   help="the link relay's --blackout: no link in [START, END) mission seconds (repeatable)")
    p.add_argument("--selector", default="regret", help="query selector: random, uniform, entropy, infogain, regret")
    from vehicle.observation import OBSERVATION_MODES
    p.add_argument("--observation", default="learned", choices=OBSERVATION_MODES,
                   help="what the vehicle sees with: 'learned' (its own camera images; it is given only the "
                        "survey area, no world file), 'learned+prior' (also a coarse prior survey map, "
                        "prior-map.npz, made from the world), 'oracle' (the paper's: the world's true topic map)")
    p.add_argument("--prior-factor", type=positive_int, default=10, metavar="N",
                   help="learned+prior: the coarse survey's block size, N x N cells of the world per survey cell")
    p.add_argument("--steps", type=positive_int, default=150, help="mission length in steps")
    p.add_argument("--step-period-s", type=positive_float, default=2.0, help="mission seconds per step")
    p.add_argument("--cell-size-m", type=positive_float, default=2.0, help="metres per map cell")
    p.add_argument("--time-scale", type=positive_float, default=20.0,
                   help="every process runs K times faster than real time")
    p.add_argument("--mission", default="demo", help="mission id scoping every Zenoh key")
    p.add_argument("--out", type=Path, default=None, help="mission folder (default runs/rehearsal-<time>)")
    p.add_argument("--seed", type=int, default=0, help="planner/selector and operator seed")
    p.add_argument("--mavlink-mode", default="guided", choices=("guided", "mission"),
                   help="how the vehicle sends waypoints to the autopilot")
    p.add_argument("--gcs", action="append", default=[], metavar="ENDPOINT",
                   help="extra MAVLink endpoint of the simulator for a ground station to watch, e.g. "
                        "udpout:127.0.0.1:14551 for QGroundControl (repeatable)")
    p.add_argument("--timeout-s", type=positive_float, default=None,
                   help="wall seconds before giving up (default: twice the mission's wall time + 60)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-signing", action="store_true",
                   help="no MAVLink 2 signing between the simulator and the vehicle (by default a new signing key "
                        "per mission, mavlink-signing.key; a --gcs ground station then needs that key to command)")
    p.add_argument("--insecure", action="store_true",
                   help="no mission key: vehicle and topside exchange unauthenticated messages (by default a new "
                        "key per mission, mission.key, authenticates every label, command and label request)")
    camera = p.add_argument_group("camera (passed to the simulator; a rehearsal looks like the sea floor)")
    from sim.world.camera_config import add_camera_arguments
    add_camera_arguments(camera)
    camera.set_defaults(camera="underwater")
    camera.add_argument("--camera-source", choices=("sim", "folder"), default="sim",
                        help="sim: the simulator answers the image query; folder: the simulator writes a still "
                             "every --stills-every-s into the mission's stills/ with EXIF times, and `corobot "
                             "camera folder:` serves them, so the vehicle places each from its pose history (the "
                             "field's camera path, end to end)")
    camera.add_argument("--stills-every-s", type=positive_float, default=1.0, metavar="S",
                        help="with --camera-source folder: mission seconds between stills")


def _number_in(text: str, lo: float, hi: float, what: str) -> float:
    import math
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not lo <= value <= hi:
        raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
    return value


def _probability(text: str) -> float:
    return _number_in(text, 0.0, 1.0, "a probability in [0, 1]")


def _non_negative(text: str) -> float:
    return _number_in(text, 0.0, float("inf"), "a number of seconds >= 0")


def _port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        port = -1
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"must be a TCP port in 0..65535, got {text!r}")
    return port


def _blackout(text: str) -> str:
    """argparse type: checked as the relay checks it (finite, 0 <= START < END); passed on as written."""
    from link.relay_config import parse_blackout
    from shared.errors import ConfigError
    try:
        start, end = parse_blackout(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(exc.problem) from None
    return f"{start:g}:{end:g}"


def check_operator(text: str) -> tuple[str, ...]:
    """The topside's operator kinds in ``text`` (``noisy+slow``); ConfigError listing the valid names."""
    from topside.operators import parse_operator_kinds
    return parse_operator_kinds(text)


def nobody_labelled(summary: dict, operator: str) -> str | None:
    """A line saying nobody labelled, if the topside sent no label; None if someone did."""
    if summary.get("labels_sent_topside", 0):
        return None
    requests = summary.get("requests_sent_by_vehicle", 0)
    who = {"web": "nobody opened the labelling page (its link is in topside.out)",
           "manual": "nobody answered at the terminal"}.get(operator, f"the {operator} bot answered nothing")
    return f"nobody labelled: the topside sent no label for {requests} label request(s); {who}"


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def commands(args: argparse.Namespace, out: Path, world: Path) -> dict[str, list[str]]:
    """The four command lines, as a user would type them (shown in the mission folder's README)."""
    vehicle_net = f"tcp/127.0.0.1:{free_port()}"
    topside_net = f"tcp/127.0.0.1:{free_port()}"
    mavlink_port = free_port(socket.SOCK_DGRAM)
    k = str(args.time_scale)
    m = args.mission
    from sim.study.link_channel import nominal_period_steps
    round_trip_s = nominal_period_steps(args.preset, step_s=1.0)  # idle request -> label, mission seconds
    ack_timeout_s = max(30.0, 3 * round_trip_s)
    argvs = {
        "sim": ["sim", "--world", str(world), "--mission", m, "--connect", vehicle_net,
                "--mavlink", f"udpout:127.0.0.1:{mavlink_port}", "--time-scale", k,
                "--state", str(out / "sim-state.json"),
                "--param", "CRB_TURN_RATE=120", "--param", f"CRB_WP_RADIUS={0.25 * args.cell_size_m}",
                *camera_flags(args),
                *[a for gcs in args.gcs for a in ("--mavlink", gcs)]],
        "topside": ["topside", "--mission", m, "--data", str(out / "topside"), "--listen", topside_net,
                    "--time-scale", k, "--operator", args.operator, "--world", str(world),
                    "--operator-seed", str(args.seed), *topside_operator_flags(args)],
        "link": ["link", "--preset", args.preset, "--mission", m, "--vehicle-connect", vehicle_net,
                 "--topside-connect", topside_net, "--time-scale", k, "--stats-file", str(out / "link-stats.json"),
                 *[f"--blackout={b}" for b in getattr(args, "blackout", [])],
                 "--data", str(out / "link")],
        "vehicle": ["vehicle", *vehicle_observation_args(args, out, world), "--mission", m,
                    "--data", str(out / "vehicle"),
                    "--mavlink", f"udpin:127.0.0.1:{mavlink_port}", "--mavlink-mode", args.mavlink_mode,
                    "--listen", vehicle_net, "--time-scale", k, "--steps", str(args.steps),
                    "--step-period-s", str(args.step_period_s), "--selector", args.selector,
                    "--seed", str(args.seed), "--request-ack-timeout-s", str(ack_timeout_s),
                    "--request-timeout-s", str(max(120.0, 10 * round_trip_s)), "--exit-when-done",
                    *vehicle_record_flags(args, out)],
    }
    if getattr(args, "camera_source", "sim") == "folder":
        stills = out / "stills"
        stills.mkdir(parents=True, exist_ok=True)
        argvs["sim"] += ["--camera-folder", str(stills), "--camera-every-s", str(args.stills_every_s)]
        # A time-scaled rehearsal on a shared host: 50 ms of scheduling delay is a mission second at x20, so
        # the pose history's tolerances are given in wall time here (the field's defaults are 2 s and 0.5 s).
        scale = float(args.time_scale)
        argvs["vehicle"] += ["--pose-max-gap-s", f"{max(2.0, 0.2 * scale):g}",
                             "--pose-max-lead-s", f"{max(0.5, 0.1 * scale):g}"]
        argvs["camera"] = ["camera", f"folder:{stills}", "--mission", m, "--connect", vehicle_net,
                           "--time-scale", k, "--size", "32x32", "--poll-s", "0.02",
                           "--max-age-s", str(max(10.0, 5 * args.stills_every_s))]
    return argvs


def _shell_word(word: str) -> str:
    """A word as typed in a shell; the signing key's ``"$(cat FILE)"`` is already typed so."""
    import shlex
    return word if word.startswith('"$(cat ') else shlex.quote(word)


def topside_operator_flags(args: argparse.Namespace) -> list[str]:
    """The topside's --epsilon/--delay-s/--web-port/--brief/--config/--no-record from the rehearsal's own."""
    flags = []
    for flag, value in (("--epsilon", getattr(args, "epsilon", None)), ("--delay-s", getattr(args, "delay_s", None)),
                        ("--web-port", getattr(args, "web_port", None)), ("--brief", getattr(args, "brief", None)),
                        ("--config", getattr(args, "config", None))):
        if value is not None:
            flags += [flag, str(value)]
    return flags + (["--no-record"] if getattr(args, "no_record", False) else [])


def vehicle_record_flags(args: argparse.Namespace, out: Path) -> list[str]:
    """--no-record, and the autopilot link's tlog (vehicle/mavlink.tlog) when the vehicle can write one."""
    flags = ["--no-record"] if getattr(args, "no_record", False) else []
    if _vehicle_takes("--tlog"):
        flags += ["--tlog", str(out / "vehicle" / "mavlink.tlog")]
    return flags


def _vehicle_takes(flag: str) -> bool:
    from vehicle.cli import add_arguments as vehicle_arguments
    parser = argparse.ArgumentParser(add_help=False)
    vehicle_arguments(parser)
    return flag in parser._option_string_actions


def add_security(args: argparse.Namespace, out: Path, argvs: dict[str, list[str]]) -> dict[str, list[str]]:
    """Make this mission's keys in ``out`` and add their flags to ``argvs``; returns the argvs to show.

    The mission key (``mission.key``, 0600) goes to the vehicle and the topside station as ``--key``
    (``--insecure`` instead with ``args.insecure``); a MAVLink 2 signing key (``mavlink-signing.key``,
    0600) to the simulator and the vehicle as ``--signing-key`` unless ``args.no_signing``. The shown
    command lines read the signing key from its file, so commands.txt holds no secret.
    """
    from shared.keyfile import write_key_file
    shown = {name: list(argv) for name, argv in argvs.items()}
    if args.insecure:
        for name in ("vehicle", "topside"):
            argvs[name] += ["--insecure"]
            shown[name] += ["--insecure"]
    else:
        key_path = out / "mission.key"
        write_key_file(key_path, force=True)
        for name in ("vehicle", "topside"):
            argvs[name] += ["--key", str(key_path)]
            shown[name] += ["--key", str(key_path)]
    if not args.no_signing:
        signing_path = out / "mavlink-signing.key"
        # 48 hex digits, not 64: a one-word passphrase both corobot and MAVProxy (`signing key WORD`)
        # hash with SHA-256 to the same key, so a --gcs MAVProxy can match it (docs/mavlink.md)
        signing_key = write_key_file(signing_path, os.urandom(24), force=True).hex()
        for name in ("sim", "vehicle"):
            argvs[name] += ["--signing-key", signing_key]
            shown[name] += ["--signing-key", f'"$(cat {signing_path})"']
    return shown


def vehicle_observation_args(args: argparse.Namespace, out: Path, world: Path) -> list[str]:
    """The vehicle's --observation flags: the oracle gets the world file, the learned modes only the area."""
    if args.observation == "oracle":
        return ["--observation", "oracle", "--world", str(world)]
    from vehicle.prior import load_prior
    topic_z, cell_size_m = load_prior(world)
    nx, ny = topic_z.shape[:2]
    argv = ["--observation", args.observation, "--area", f"{nx}x{ny}", "--cell-size-m", repr(float(cell_size_m))]
    if args.observation == "learned+prior":
        argv += ["--prior-map", str(out / "prior-map.npz")]
    return argv


def write_prior_map(args: argparse.Namespace, out: Path, world: Path) -> Path | None:
    """learned+prior: the coarse survey of the world (``--prior-factor`` cells a block) as out/prior-map.npz."""
    if args.observation != "learned+prior":
        return None
    from sim.world.survey import coarse_survey, save_prior_map
    from vehicle.prior import load_prior
    topic_z, c = load_prior(world)
    nx, ny = topic_z.shape[:2]
    return save_prior_map(out / "prior-map.npz", coarse_survey(topic_z, args.prior_factor),
                          extent_north_m=nx * c, extent_east_m=ny * c)


def camera_flags(args: argparse.Namespace) -> list[str]:
    """The simulator's --camera/--water/--altitude-m from the rehearsal's own."""
    flags = ["--camera", getattr(args, "camera", None) or "underwater"]
    if getattr(args, "water", None) is not None:
        flags += ["--water", args.water]
    if getattr(args, "altitude_m", None) is not None:
        flags += ["--altitude-m", str(args.altitude_m)]
    return flags


class Monitor:
    """Watches the vehicle side's telemetry and status (before the link, so progress shows at any bitrate)."""

    def __init__(self, endpoint: str, mission: str, key: Path | None = None, stop=None) -> None:
        from shared import auth, topics
        from shared.keyfile import load_key_file
        from shared.codec import decode
        from shared.zenoh_config import open_session
        self.step = 0
        self.state = "idle"
        self.detail = ""
        self._decode = decode
        # With the mission key, only what the vehicle sealed counts (a forged "done" must not end the rehearsal).
        self._verifier = auth.Verifier(load_key_file(key), {auth.Sender.VEHICLE}) if key is not None else None
        # stop (Ctrl-C) is honoured while the vehicle's hub is not up yet (shared.lifecycle.Stopped)
        self.session = open_session(connect=[endpoint], stop=stop, network="vehicle")
        self._sub = self.session.declare_subscriber(topics.vehicle_out_all(mission), self._on_sample)

    def _on_sample(self, sample) -> None:
        try:
            data = sample.payload.to_bytes()
            data = self._verifier.open(data) if self._verifier is not None else data
            msg = self._decode(data)
        except Exception:
            return
        if hasattr(msg, "mission_step"):
            self.step = max(self.step, msg.mission_step)
        if type(msg).__name__ == "MissionStatus":
            self.state, self.detail = msg.state.value, msg.detail
            self.step = max(self.step, msg.step)

    def close(self) -> None:
        self._sub.undeclare()
        self.session.close()


def start(name: str, argv: list[str], out: Path) -> subprocess.Popen:
    console = (out / f"{name}.out").open("w")
    return subprocess.Popen([sys.executable, "-m", "corobot", *argv], stdout=console, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL)


def stop_all(procs: dict[str, subprocess.Popen], timeout_s: float = 15.0) -> dict[str, int]:
    """SIGINT every process still running, wait, SIGKILL what does not stop; return exit codes."""
    for p in procs.values():
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    deadline = time.monotonic() + timeout_s
    codes = {}
    for name, p in procs.items():
        try:
            codes[name] = p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            codes[name] = p.wait()
    return codes


def prepare_mission(args: argparse.Namespace, out: Path):
    """(world file, the four command lines): the mission folder written -- world, prior map, keys,
    commands.txt -- as ``rehearse`` and the fault harness (sim/rehearsal/faults.py) both need it."""
    from sim.world.world_file import resolve_world, save_world
    wf = resolve_world(args.world, cell_size_m=None if args.world.endswith(".npz") else args.cell_size_m)
    world = save_world(out / "world.npz", wf.world, cell_size_m=wf.cell_size_m, camera_seed=wf.camera_seed,
                       name=wf.name)
    write_prior_map(args, out, world)
    argvs = commands(args, out, world)
    shown = add_security(args, out, argvs)
    (out / "commands.txt").write_text("".join("corobot " + " ".join(_shell_word(w) for w in a) + "\n"
                                              for a in shown.values()))
    return wf, argvs


def run(args: argparse.Namespace) -> int:
    from sim.rehearsal.report import summarise, write_report
    from shared.errors import ConfigError
    from shared.lifecycle import Stopped
    from shared.logs import setup_logging

    from vehicle.executive import ExecutiveConfig
    setup_logging("WARNING")
    ExecutiveConfig(selector=args.selector).validate()  # fail before starting anything
    operator_kinds = check_operator(args.operator)  # so does an unknown operator (one line naming the valid ones)
    if "manual" in operator_kinds:  # its processes have no terminal: it would wait for a keyboard, label nothing
        raise ConfigError("operator", "manual needs a terminal, which a rehearsal's topside does not have: use "
                                      "--operator web (its login link is printed here), or run the topside line of "
                                      "commands.txt yourself")
    if args.config is not None and not args.config.is_file():
        raise ConfigError("config", f"{args.config} is not a file")
    from link.presets import PRESETS
    if args.preset not in PRESETS:  # and an unknown link preset
        raise ConfigError("preset", f"unknown preset {args.preset!r} (known: {', '.join(PRESETS)})")
    out = args.out or Path("runs") / f"rehearsal-{datetime.now():%Y%m%d-%H%M%S}"
    if (out / "vehicle" / "observations.jsonl").exists():
        raise ConfigError("out", f"{out} already holds a mission: choose a new --out")
    ensure_dir(out, "--out")
    wf, argvs = prepare_mission(args, out)
    mission_wall_s = args.steps * args.step_period_s / args.time_scale
    timeout_s = args.timeout_s or 2 * mission_wall_s + 60
    print(f"rehearsal {args.mission}: {wf.name}, {args.steps} steps, link {args.preset}, operator "
          f"{args.operator}, selector {args.selector}, observation {args.observation}, x{args.time_scale:g} "
          f"(about {mission_wall_s:.0f} s) -> {out}")

    interrupted = threading.Event()
    previous = signal.signal(signal.SIGINT, lambda *_: interrupted.set())
    signal.signal(signal.SIGTERM, lambda *_: interrupted.set())
    procs: dict[str, subprocess.Popen] = {}
    monitor = None
    try:
        for name in (n for n in PROCESSES if n in argvs):
            procs[name] = start(name, argvs[name], out)
        try:
            monitor = Monitor(argvs["vehicle"][argvs["vehicle"].index("--listen") + 1], args.mission,
                              key=None if args.insecure else (out / "mission.key"), stop=interrupted)
        except Stopped:  # Ctrl-C before the vehicle's hub was up
            pass
        except Exception as exc:  # the vehicle never came up: say why, from its own output
            print(f"cannot watch the mission ({exc}); {early_exits(procs, out) or 'no process exited'}",
                  file=sys.stderr)
        else:
            wait_for_vehicle(procs, monitor, args, timeout_s, interrupted, out)
    finally:
        codes = stop_all(procs)
        if monitor is not None:
            monitor.close()
        signal.signal(signal.SIGINT, previous)
    summary = summarise(out, codes)
    write_report(out, summary)
    print(summary["text"])
    nobody = nobody_labelled(summary, args.operator)
    if nobody:
        print(nobody)
    if interrupted.is_set():
        return 130
    if nobody and not set(operator_kinds) & {"web", "manual"}:
        return 1  # a bot that labels nothing is broken; a person who did not label is only reported
    return 0 if summary["ok"] else 1


def early_exits(procs: dict[str, subprocess.Popen], out: Path) -> str:
    """'<name> exited with N: <its last output line>' for every process that already stopped."""
    lines = []
    for name, p in procs.items():
        if p.poll() is not None:
            tail = [line for line in (out / f"{name}.out").read_text().splitlines() if line.strip()][-1:]
            lines.append(f"{name} exited with {p.returncode}: {tail[0] if tail else '(no output)'}")
    return "; ".join(lines)


class ConsoleLink:
    """Finds the web console's login link (``open http://...?token=...``) in the topside's output, once."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.found = False

    def poll(self) -> str | None:
        import re
        if self.found or not self.path.exists():
            return None
        match = re.search(r"open (https?://\S+\?token=\S+)", self.path.read_text(errors="replace"))
        if match:
            self.found = True
            return match.group(1)
        return None


class Milestones:
    """Progress for a log: a line at each quarter of the mission (and when the state changes), not a bar."""

    def __init__(self, total: int) -> None:
        self.total = total
        self.next_quarter = 1
        self.state = None

    def line(self, step: int, state: str) -> str | None:
        quarter = 4 * step // self.total if self.total else 4
        if quarter >= self.next_quarter or state != self.state:
            self.next_quarter = max(self.next_quarter, quarter + 1)
            self.state = state
            return f"mission: step {step}/{self.total} ({state})"
        return None


def wait_for_vehicle(procs, monitor, args, timeout_s: float, interrupted: threading.Event, out: Path) -> None:
    from tqdm import tqdm
    deadline = time.monotonic() + timeout_s
    console = ConsoleLink(out / "topside.out") if "web" in args.operator.split("+") else None
    # disable=None: no bar when stderr is not a terminal (a log gets a few lines, not a redraw each 0.2 s)
    with tqdm(total=args.steps, unit="step", disable=True if args.no_progress else None, desc="mission") as bar:
        quiet = Milestones(args.steps) if bar.disable and not args.no_progress else None
        while not interrupted.is_set():
            if console is not None and (url := console.poll()):
                bar.write(f"operator console: {url}", file=sys.stdout)
                sys.stdout.flush()
            if quiet is not None and (line := quiet.line(min(monitor.step, args.steps), monitor.state)):
                print(line, file=sys.stderr, flush=True)
            bar.update(min(monitor.step, args.steps) - bar.n)
            bar.set_postfix_str(monitor.state)
            if procs["vehicle"].poll() is not None:
                break
            if any(p.poll() is not None for p in procs.values()):
                print(f"\n{early_exits(procs, out)} (logs in {out})", file=sys.stderr)
                break
            if time.monotonic() > deadline:
                print(f"\ngave up after {timeout_s:.0f} s", file=sys.stderr)
                break
            interrupted.wait(0.2)
        bar.update(min(monitor.step, args.steps) - bar.n)
