"""The onboard mission executive as a long-running node (``corobot vehicle``).

It drives the autopilot over MAVLink, takes an image from the onboard camera at
every step, learns from the labels that come back over the link, and sends
label requests, telemetry and status topside through Zenoh (the link relay
carries them). Everything it must not lose is in --data; restarting with the
same --data resumes the mission where it stopped. Ctrl-C / SIGTERM stop it
cleanly.
"""

from __future__ import annotations

import argparse
import logging
import threading
from dataclasses import dataclass, field
from pathlib import Path

from shared.cli_support import positive_float, positive_int
from shared.lifecycle import stop_on_signals
from shared.zenoh_config import add_zenoh_arguments
from vehicle.mavlink_adapter import MavlinkConfig
from vehicle.node import VehicleNodeConfig

log = logging.getLogger("corobot.vehicle")


@dataclass(frozen=True, slots=True, kw_only=True)
class VehicleProcessConfig:
    world: str = ""  # world file (.npz): the prior topic map
    data_dir: str = ""  # default: vehicle-data/<mission>
    time_scale: float = 1.0
    camera_timeout_s: float = 2.0  # wall seconds to wait for the camera each step
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    node: VehicleNodeConfig = field(default_factory=VehicleNodeConfig)
    mavlink: MavlinkConfig = field(default_factory=MavlinkConfig)

    def validate(self) -> None:
        from shared.config import positive
        from shared.errors import ConfigError
        if not self.world:
            raise ConfigError("world", "a world file is required (--world, written by 'corobot sim --save-world')")
        positive("time_scale", self.time_scale)
        positive("camera_timeout_s", self.camera_timeout_s)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="TOML file: top-level keys of the process, [node] and [mavlink] tables")
    p.add_argument("--world", help="world file (.npz) with the prior topic map (the oracle observation model)")
    p.add_argument("--mission", help="mission id scoping every Zenoh key (default demo)")
    p.add_argument("--data", help="folder for observations, images, requests, labels (default vehicle-data/<mission>)")
    p.add_argument("--mavlink", help="autopilot connection, pymavlink syntax (default udpin:127.0.0.1:14550)")
    p.add_argument("--mavlink-mode", choices=("guided", "mission"),
                   help="send waypoints as guided setpoints or as an uploaded mission (default guided)")
    p.add_argument("--signing-key", help="MAVLink 2 signing key: 64 hex digits or a passphrase")
    p.add_argument("--steps", type=positive_int, help="mission length in steps (default 300)")
    p.add_argument("--step-period-s", type=positive_float, help="mission seconds per one-cell step (default 2)")
    p.add_argument("--selector", help="query selector: random, uniform, entropy, infogain, regret (default regret)")
    p.add_argument("--thumbnail-bytes", type=positive_int, help="JPEG budget of each label request (default 300)")
    p.add_argument("--request-timeout-s", type=positive_float,
                   help="give up on an unanswered label request after this many mission seconds (default 900)")
    p.add_argument("--request-ack-timeout-s", type=positive_float,
                   help="a label request topside has not acknowledged after this many mission seconds is "
                        "taken as lost and the selector chooses again (default 300)")
    p.add_argument("--telemetry-period-s", type=positive_float, help="telemetry period, mission seconds (default 10)")
    p.add_argument("--wait-for-start", action="store_true", help="stay IDLE until an operator START arrives")
    p.add_argument("--exit-when-done", action="store_true", help="exit once the mission is complete or aborted")
    p.add_argument("--time-scale", type=positive_float, help="run K times faster than real time (default 1)")
    p.add_argument("--camera-timeout-s", type=positive_float, help="wall seconds to wait for each image (default 2)")
    p.add_argument("--seed", type=int, help="planner and selector seed (default 0)")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"), help="log level")
    add_zenoh_arguments(p, side="vehicle")


def config_from_args(args: argparse.Namespace) -> VehicleProcessConfig:
    from shared.config import build_config
    mission_mode = {}
    if args.mavlink_mode == "mission":
        # An uploaded mission takes a few round trips: upload one primitive's worth of plan (5 cells)
        # of the best trajectory every 5 steps instead of a setpoint every step.
        mission_mode = {"node.waypoints_ahead": 10, "node.plan_every_steps": 5}
    overrides = {
        "world": args.world, "data_dir": args.data, "time_scale": args.time_scale,
        "camera_timeout_s": args.camera_timeout_s,
        "listen": args.listen or None, "connect": args.connect or None,
        "node.mission_id": args.mission, "node.n_steps": args.steps, "node.step_period_s": args.step_period_s,
        "node.selector": args.selector, "node.thumbnail_bytes": args.thumbnail_bytes,
        "node.request_timeout_s": args.request_timeout_s, "node.request_ack_timeout_s": args.request_ack_timeout_s, "node.telemetry_period_s": args.telemetry_period_s,
        "node.autostart": False if args.wait_for_start else None,
        "node.exit_when_done": True if args.exit_when_done else None, "node.seed": args.seed,
        "mavlink.connection": args.mavlink, "mavlink.mode": args.mavlink_mode,
        "mavlink.signing_key": args.signing_key,
        **mission_mode,
    }
    return build_config(VehicleProcessConfig, args.config, overrides)


def setup_logging(level: str, log_file: Path | None) -> None:
    handlers: list[logging.Handler] = [logging.StreamHandler()]
    if log_file is not None:
        log_file.parent.mkdir(parents=True, exist_ok=True)
        handlers.append(logging.FileHandler(log_file))
    logging.basicConfig(level=level, handlers=handlers, force=True,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def main(config: VehicleProcessConfig, stop: threading.Event | None = None) -> int:
    import zenoh

    from shared.clock import ScaledClock
    from shared.zenoh_config import session_json5
    from vehicle.mavlink_adapter import MavlinkVehicle
    from vehicle.node import VehicleNode
    from vehicle.prior import load_prior
    from vehicle.store import VehicleStore
    from vehicle.zenoh_io import ZenohCamera, ZenohTransport

    config.validate()
    topic_z, cell_size_m = load_prior(config.world)
    data_dir = Path(config.data_dir or f"vehicle-data/{config.node.mission_id}")
    stop = stop or threading.Event()
    clock = ScaledClock(config.time_scale)
    session = zenoh.open(zenoh.Config.from_json5(session_json5(config.listen, config.connect)))
    transport = ZenohTransport(session, config.node.mission_id)
    node = VehicleNode(config.node, topic_z=topic_z, cell_size_m=cell_size_m,
                       vehicle=MavlinkVehicle(config.mavlink, clock=clock),
                       camera=ZenohCamera(session, config.node.mission_id, config.camera_timeout_s),
                       transport=transport, store=VehicleStore(data_dir))
    try:
        node.setup(clock.now())
        # a loop turn every 50 ms of wall time, or finer when time runs faster than a step allows
        tick_wall_s = min(0.05, config.node.step_period_s / config.time_scale / 4)
        while not stop.is_set():
            node.step(clock.now())
            if node.finished and config.node.exit_when_done:
                break
            stop.wait(tick_wall_s)
    finally:
        node.shutdown(clock.now())
        transport.close()
        session.close()
        log.info("vehicle node stopped at step %d: %s", node.step_index, node.counters)
    return 0


def run(args: argparse.Namespace) -> int:
    config = config_from_args(args)
    config.validate()
    from vehicle.prior import load_prior
    load_prior(config.world)  # a bad world file is reported before anything is written
    data_dir = Path(config.data_dir or f"vehicle-data/{config.node.mission_id}")
    setup_logging(args.log_level, data_dir / "vehicle.log")
    with stop_on_signals() as stop:
        return main(config, stop)
