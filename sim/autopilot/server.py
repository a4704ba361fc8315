"""Socket shell around :class:`~sim.autopilot.core.AutopilotCore`, and the ``corobot sim`` process main.

Theory of operation: :class:`SimServer` opens one pymavlink connection per
endpoint string (``udpout:HOST:PORT`` like ArduPilot SITL sending to a GCS,
``udpin:HOST:PORT`` to wait for a GCS to send first, ``tcpin:HOST:PORT`` to
listen like SITL's 5760, ``tcp:HOST:PORT`` to dial out, or a serial device).
Each :meth:`SimServer.step` drains every connection without blocking, hands
each decoded message to the core, steps the core to ``clock.now()`` and writes
everything the core returned to every connection. It then calls the optional
``on_state(SimState)`` hook (the camera renderer plugs in there).

Undecodable bytes, bad CRCs and (with signing on) unsigned or wrongly signed
packets come out of pymavlink as BAD_DATA; they are counted, logged (rate
limited) and dropped, never fatal. On UDP each datagram is parsed on its own
(:mod:`shared.mavlink_datagrams`), so garbage never swallows the next frames.

Signing: with a key, every outgoing packet is signed and every incoming packet
must carry a valid signature for that key; others are refused. The key is 64
hex digits (32 bytes) or a passphrase hashed with SHA-256, the same
derivation MAVProxy's ``signing setup PASSPHRASE`` uses. Signatures are
verified before any replay state moves (:class:`shared.mavlink_signing.
SignatureGuard`, in place of pymavlink's check, which a forged frame defeats),
and on ``udpin`` a sender gets our stream only after a verified frame
(:mod:`shared.mavlink_datagrams`).

:meth:`pause` makes the server deaf and mute (the link goes away) while the
simulated vehicle keeps moving; :meth:`resume` brings the link back. Tests use
this to exercise heartbeat loss.

The process (:func:`main`, :class:`SimProcess`) wraps the server. Without a
world it is the MAVLink autopilot alone, as before. With ``world`` (a spec
such as ``voronoi:1`` or a saved ``.npz`` world file, see
:mod:`sim.world.world_file`) :meth:`SimProcess.setup` resolves the world, writes it
to ``save_world`` if asked (before anything starts, so other processes can
read it), starts the vehicle at the map's centre cell unless
``start_at_map_centre`` is off (``--start`` turns it off) or ``state_file``
holds the state a previous run saved (``--state``: position, depth, heading,
armed and mode, saved every ``state_period_s`` wall seconds and at shutdown;
then it resumes there and logs "resumed at cell (ix, iy)"; AUTO resumes as
GUIDED holding, since the uploaded mission is not kept; the battery is saved, not restored), opens one Zenoh
session and serves the camera there (:class:`sim.world.camera_node.CameraNode`).
:meth:`SimProcess.shutdown` undeclares the camera, closes the session and the
MAVLink connections, in that order, and tolerates a half-done setup.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402  (MAVLINK20 must be set first)

from corobot.shared.clock import Clock, ScaledClock, load_json_state, save_json_atomic  # noqa: E402
from corobot.shared.errors import ConfigError, CorobotError  # noqa: E402
from corobot.shared.lifecycle import stop_on_signals  # noqa: E402
from corobot.shared.mavlink_datagrams import receive_messages  # noqa: E402
from corobot.shared.mavlink_signing import enable_signing, guard_of, signing_key_bytes  # noqa: E402
from corobot.shared.topics import validate_mission_id  # noqa: E402
from corobot.shared.zenoh_config import check_endpoint  # noqa: E402
from corobot.sim.autopilot.core import AutopilotConfig, AutopilotCore, SimState  # noqa: E402
from corobot.sim.autopilot.params import ParamStore  # noqa: E402

log = logging.getLogger(__name__)

#: Largest square camera image whose encoded CameraImage fits shared.codec.DEFAULT_MAX_BYTES (128 KiB).
DECODE_SAFE_PX = 208
#: Side of a camera image in pixels: 128 shows a person the seabed's texture (the console, the record) and
# renders in ~40 ms; perception scales every image to its own canonical size (vehicle/perception.py)
CAMERA_PX = 128

ENDPOINT_PREFIXES = ("udpin:", "udpout:", "udp:", "tcpin:", "tcp:", "udpbcast:")


@dataclass(frozen=True, slots=True, kw_only=True)
class SimServerConfig:
    endpoints: tuple[str, ...] = ("udpout:127.0.0.1:14550",)
    baud: int = 115200  # serial endpoints only (a flight controller's USB ignores it; a SiK radio wants 57600)
    autopilot: AutopilotConfig = field(default_factory=AutopilotConfig)
    params: tuple[tuple[str, float], ...] = ()
    signing_key: str | None = None
    time_scale: float = 1.0
    loop_period_s: float = 0.005  # wall seconds between steps
    # World and camera (only used when ``world`` is set; without it there is no camera and no Zenoh).
    world: str | None = None  # a world spec (voronoi:SEED, image:SEED, file:PATH[:SEED]) or a .npz world file
    save_world: str | None = None  # write the world file here before starting
    cell_size_m: float | None = None  # metres per cell; None: the world file's, or 1.0 for a spec
    camera_seed: int | None = None  # None: the world file's, or 0 for a spec
    camera_px: int = CAMERA_PX
    camera_folder: str | None = None  # write stills here (EXIF-timed PNGs) instead of answering the image query
    camera_every_s: float = 1.0  # mission seconds between stills (with camera_folder)
    start_at_map_centre: bool = True  # with a world, start at its centre cell (ignores autopilot.start_*)
    state_file: str | None = None  # keep the vehicle's state here; a restart resumes from it (beats the start)
    state_period_s: float = 2.0  # wall seconds between saves of state_file (and one at shutdown)
    mission_id: str = "demo"
    zenoh_listen: tuple[str, ...] = ()
    zenoh_connect: tuple[str, ...] = ()
    zenoh_connect_timeout_s: float = 30.0  # wall seconds a zenoh_connect waits at start for its hub

    def validate(self) -> None:
        if not self.endpoints:
            raise ConfigError("endpoints", "at least one --mavlink endpoint is needed")
        for ep in self.endpoints:
            if not (ep.startswith(ENDPOINT_PREFIXES) or ep.startswith("/dev/") or ep.upper().startswith("COM")):
                raise ConfigError(
                    "endpoints",
                    f"{ep!r} is not a MAVLink endpoint; use e.g. udpout:127.0.0.1:14550, "
                    "udpin:0.0.0.0:14550, tcpin:127.0.0.1:5760, tcp:HOST:PORT or a serial device",
                )
        if isinstance(self.baud, bool) or not isinstance(self.baud, int) or self.baud <= 0:
            raise ConfigError("baud", f"must be a positive integer (e.g. 57600), got {self.baud!r}")
        if not self.time_scale > 0:
            raise ConfigError("time_scale", f"must be > 0, got {self.time_scale!r}")
        if not self.loop_period_s > 0:
            raise ConfigError("loop_period_s", f"must be > 0, got {self.loop_period_s!r}")
        if not self.state_period_s > 0:
            raise ConfigError("state_period_s", f"must be > 0, got {self.state_period_s!r}")
        if self.state_file is not None and not self.state_file.strip():
            raise ConfigError("state_file", "must name a file (e.g. mission/sim-state.json)")
        if self.signing_key is not None:
            signing_key_bytes(self.signing_key)
        try:
            ParamStore(overrides=dict(self.params))
        except (ValueError, TypeError) as exc:
            raise ConfigError("params", str(exc)) from None
        self.autopilot.validate()
        self._validate_world()

    def _validate_world(self) -> None:
        if self.world is not None and not self.world.strip():
            raise ConfigError("world", "must not be empty (e.g. voronoi:1 or mission/world.npz)")
        if self.save_world is not None and self.world is None:
            raise ConfigError("save_world", "needs a world to save: give --world as well")
        if self.cell_size_m is not None and not (math.isfinite(self.cell_size_m) and self.cell_size_m > 0):
            raise ConfigError("cell_size_m", f"must be a finite number > 0, got {self.cell_size_m!r}")
        if self.camera_seed is not None and self.camera_seed < 0:
            raise ConfigError("camera_seed", f"must be >= 0, got {self.camera_seed!r}")
        if self.camera_folder and self.world is None:
            raise ConfigError("camera_folder", "writes the world's camera images, which needs --world")
        if not (isinstance(self.camera_every_s, (int, float)) and self.camera_every_s > 0):
            raise ConfigError("camera_every_s", f"must be > 0, got {self.camera_every_s!r}")
        if not 4 <= self.camera_px <= 256:
            raise ConfigError(
                "camera_px", f"must be in [4, 256] (a CameraImage carries at most 256x256), got {self.camera_px!r}"
            )
        try:
            validate_mission_id(self.mission_id)
        except ValueError as exc:
            raise ConfigError("mission_id", str(exc)) from None
        for ep in self.zenoh_listen:
            check_endpoint(ep, "zenoh_listen")
        for ep in self.zenoh_connect:
            check_endpoint(ep, "zenoh_connect")
        from corobot.shared.zenoh_config import check_connect_timeout

        check_connect_timeout(self.zenoh_connect_timeout_s, "zenoh_connect_timeout_s")


def load_sim_state(path: Path) -> dict[str, Any] | None:
    """The vehicle state saved by :meth:`SimServer.save_state` in ``path``, or None (none, or unusable: logged)."""
    raw = load_json_state(path)
    if raw is None:
        return None
    try:
        state: dict[str, Any] = {k: float(raw[k]) for k in ("north_m", "east_m", "depth_m", "heading_rad")}
        if not all(math.isfinite(v) for v in state.values()) or state["depth_m"] < 0:
            raise ValueError("a position that is not finite, or above the surface")
        state["armed"] = bool(raw.get("armed", False))
        state["mode"] = int(raw["mode"]) if "mode" in raw else None
        state["frame"] = str(raw.get("frame", "sub"))  # files from before --frame were all ArduSub
    except (KeyError, TypeError, ValueError) as exc:
        log.warning("simulator state file %s is unusable (%s): starting afresh", path, exc)
        return None
    return state


class SimServer:
    """construct -> setup() -> step() repeatedly (or run()) -> shutdown()."""

    def __init__(
        self,
        config: SimServerConfig | None = None,
        clock: Clock | None = None,
        on_state: Callable[[SimState], None] | None = None,
    ) -> None:
        self.config = config or SimServerConfig()
        self.config.validate()
        self.clock = clock or ScaledClock(self.config.time_scale)
        self.on_state = on_state
        try:
            params = ParamStore(overrides=dict(self.config.params))
        except ValueError as exc:
            raise ConfigError("params", str(exc)) from None
        self.state_path = Path(self.config.state_file) if self.config.state_file else None
        self.resumed_state = load_sim_state(self.state_path) if self.state_path else None
        autopilot = self.config.autopilot
        r = self.resumed_state
        if r is not None:  # start where the last run left the vehicle
            autopilot = replace(
                autopilot,
                start_north_m=r["north_m"],
                start_east_m=r["east_m"],
                start_depth_m=r["depth_m"],
                start_heading_deg=math.degrees(r["heading_rad"]),
            )
        self.core = AutopilotCore(autopilot, params)
        if r is not None:
            self.core.set_armed(r["armed"])
            frame = self.core.frame
            role = frame.role(r["mode"]) if r["mode"] is not None and r["frame"] == frame.name else None
            if role == "auto":  # AUTO needs the mission, which is not kept: hold until the GCS uploads it again
                self.core.set_mode(frame.default_for_role["guided"])
            elif role is not None:
                self.core.set_mode(r["mode"])
            r["mode_name"] = self.core.mode_name
        self._next_state_save_wall_s = 0.0
        self._conns: list[Any] = []
        self._paused = False
        self.bad_packets = 0
        self.refused_signatures = 0
        self.messages_handled = 0
        self._lock = threading.Lock()
        # sim-counters.json beside the state file (shared/counters_file.py), saved with the state
        self.counters_file = None
        if self.state_path is not None:
            from corobot.shared.counters_file import CountersFile

            self.counters_file = CountersFile(
                self.state_path.parent,
                "sim",
                self.config.mission_id,
                clock=self.clock.now,
                file_name="sim-counters.json",
            )

    # -- lifecycle --------------------------------------------------------------------------
    def setup(self) -> None:
        ap = self.config.autopilot
        key = signing_key_bytes(self.config.signing_key) if self.config.signing_key else None
        if self.config.signing_key and len(self.config.signing_key.split()) > 1:
            log.warning(
                "the signing passphrase has several words; MAVProxy's `signing key` hashes only the first, "
                "so MAVProxy will not match it: use one word or 64 hex digits (docs/mavlink.md)"
            )
        for ep in self.config.endpoints:
            try:
                conn = mavutil.mavlink_connection(
                    ep,
                    source_system=ap.system_id,
                    source_component=ap.component_id,
                    dialect="ardupilotmega",
                    autoreconnect=True,
                    baud=self.config.baud,
                )
            except OSError as exc:
                self.shutdown()
                raise CorobotError(f"cannot open MAVLink endpoint {ep!r}: {exc}") from None
            if key is not None:  # our own check around pymavlink's: a forged frame moves no replay state
                enable_signing(conn, key)
            self._conns.append(conn)
            log.info("simulated autopilot %d/%d on %s%s", ap.system_id, ap.component_id, ep, " (signed)" if key else "")

    def save_state(self) -> None:
        """Write the vehicle's state to ``state_file`` (atomically; errors logged). No-op without one."""
        if self.state_path is None:
            return
        st = self.core.vehicle.state
        state = {
            "version": 1,
            "north_m": st.north_m,
            "east_m": st.east_m,
            "depth_m": st.depth_m,
            "heading_rad": st.heading_rad,
            "battery_pct": st.battery_pct,
            "armed": bool(self.core.armed),
            "frame": self.core.frame.name,
            "mode": int(self.core.mode),
            "mode_name": self.core.mode_name,
            "mission_seq": int(self.core.mission_seq),
        }
        try:
            save_json_atomic(self.state_path, state)
        except (OSError, ValueError) as exc:
            log.warning("cannot save the simulator state to %s: %s", self.state_path, exc)
        if self.counters_file is not None:
            self.counters_file.save(*self.counters_now())

    def counters_now(self) -> tuple[dict, dict, dict, dict]:
        """What the simulator's counters file holds: (counters, refused, dropped, extra), docs/processes.md."""
        mavlink: dict[str, int] = {}
        for g in filter(None, map(guard_of, self._conns)):
            for reason, n in g.refused.items():
                mavlink[reason] = mavlink.get(reason, 0) + n
        if not mavlink and self.refused_signatures:  # no guard of ours to say why: the one count there is
            mavlink = {"refused": self.refused_signatures}
        return (
            {"messages_handled": self.messages_handled},
            {"mavlink": mavlink},
            {"bad_packets": self.bad_packets},
            {"mission_seq": int(self.core.mission_seq)},
        )

    def shutdown(self) -> None:
        if self._conns:
            self.save_state()
        for conn in self._conns:
            try:
                conn.close()
            except Exception:  # closing is best effort
                log.debug("error closing %s", conn, exc_info=True)
        self._conns = []

    def pause(self) -> None:
        """Go silent and ignore input (the link is lost); the vehicle keeps moving."""
        with self._lock:
            self._paused = True

    def resume(self) -> None:
        with self._lock:
            self._paused = False

    @property
    def paused(self) -> bool:
        return self._paused

    # -- loop -------------------------------------------------------------------------------
    def step(self) -> None:
        """Non-blocking: drain input, step the core, send its output, report state."""
        with self._lock:
            now = self.clock.now()
            out: list[Any] = []
            for conn in self._conns:
                for msg in self._drain(conn):
                    if not self._paused:
                        self.messages_handled += 1
                        out += self.core.handle(msg, now)
            out += self.core.step(now)
            if not self._paused:
                self._send(out)
            if self.on_state is not None:
                try:
                    self.on_state(self.core.sim_state(now))
                except Exception:
                    log.exception("on_state hook failed; continuing")

    def run(self, stop: threading.Event) -> None:
        scale = getattr(self.clock, "scale", 1.0)
        while not stop.is_set():
            self.step()
            wall = time.monotonic()
            if self.state_path is not None and wall >= self._next_state_save_wall_s:
                self.save_state()  # a kill -9 loses at most state_period_s of wall time of motion
                self._next_state_save_wall_s = wall + self.config.state_period_s
            self.clock.sleep(self.config.loop_period_s * scale)

    def _drain(self, conn: Any, limit: int = 1000) -> list[Any]:
        msgs: list[Any] = []
        try:
            for msg in receive_messages(conn, max_reads=limit):
                self._keep(msg, msgs)
        except Exception as exc:  # a socket hiccup or parser error must not kill the autopilot
            log.warning("receive error on %s: %s", getattr(conn, "address", conn), exc)
        return msgs

    def _keep(self, msg: Any, msgs: list[Any]) -> None:
        """Count and drop BAD_DATA and our own echo; append the rest to ``msgs``."""
        kind = msg.get_type()
        if kind == "BAD_DATA":
            reason = str(getattr(msg, "reason", ""))
            if "signature" in reason.lower():
                self.refused_signatures += 1
                if self.refused_signatures in (1, 10, 100) or self.refused_signatures % 1000 == 0:
                    guards = [g for g in map(guard_of, self._conns) if g is not None]
                    log.warning(
                        "refused %d signed-link packets (%s)",
                        self.refused_signatures,
                        "; ".join(g.why() for g in guards) or "unsigned or wrongly signed",
                    )
            else:
                self.bad_packets += 1
                if self.bad_packets in (1, 10, 100) or self.bad_packets % 1000 == 0:
                    log.info("ignored %d undecodable packets (last: %s)", self.bad_packets, reason)
            return
        if (
            msg.get_srcSystem() == self.config.autopilot.system_id
            and msg.get_srcComponent() == self.config.autopilot.component_id
        ):
            return  # our own echo (e.g. on a broadcast link)
        msgs.append(msg)

    def _send(self, msgs: list[Any]) -> None:
        for msg in msgs:
            for conn in self._conns:
                try:
                    conn.mav.send(msg)
                except Exception as exc:  # e.g. no TCP client yet, or the peer went away
                    log.debug("send %s on %s failed: %s", msg.get_type(), getattr(conn, "address", conn), exc)


class SimProcess:
    """The ``corobot sim`` process: :class:`SimServer`, plus the world's camera on Zenoh when a world is given.

    construct (pure config) -> setup() -> step() repeatedly (or run()) -> shutdown().
    After setup: ``server``, and with a world ``world_file``, ``camera`` and ``session``.
    """

    def __init__(
        self,
        config: SimServerConfig | None = None,
        clock: Clock | None = None,
        on_state: Callable[[SimState], None] | None = None,
    ) -> None:
        self.config = config or SimServerConfig()
        self.config.validate()
        self.clock = clock
        self.on_state = on_state
        self.server: SimServer | None = None
        self.world_file: Any = None
        self.camera: Any = None
        self.stills: Any = None
        self.session: Any = None

    def setup(self, stop: threading.Event | None = None) -> None:
        config = self.config
        try:
            if config.world is not None:
                from corobot.sim.world.world_file import resolve_world, save_world

                self.world_file = wf = resolve_world(
                    config.world, cell_size_m=config.cell_size_m, camera_seed=config.camera_seed
                )
                if config.save_world:
                    try:
                        path = save_world(
                            config.save_world,
                            wf.world,
                            cell_size_m=wf.cell_size_m,
                            camera_seed=wf.camera_seed,
                            name=wf.name,
                            photo=wf.photo,
                            photo_view_cells=wf.photo_view_cells,
                        )
                    except OSError as exc:
                        raise CorobotError(f"cannot write the world file {config.save_world}: {exc}") from None
                    log.info("world %r written to %s", wf.name, path)
                if config.start_at_map_centre:
                    north, east = wf.centre_ned()
                    config = replace(
                        config, autopilot=replace(config.autopilot, start_north_m=north, start_east_m=east)
                    )
                from corobot.sim.world.camera_node import CameraNode

                if config.camera_px > DECODE_SAFE_PX:
                    log.warning(
                        "--camera-px %d: images of %d bytes exceed shared.codec.decode's default "
                        "max_bytes; readers must pass max_bytes (or use <= %d px)",
                        config.camera_px,
                        config.camera_px**2 * 3,
                        DECODE_SAFE_PX,
                    )
                self.camera = CameraNode(wf, mission_id=config.mission_id, tile_px=config.camera_px)
            self.server = SimServer(config, self.clock, self._on_state)
            r = self.server.resumed_state
            if r is not None:
                where = (
                    f"cell {self.world_file.cell_of(r['north_m'], r['east_m'])}"
                    if self.world_file is not None
                    else f"north {r['north_m']:.1f} m, east {r['east_m']:.1f} m"
                )
                log.info(
                    "resumed at %s, depth %.1f m, %s%s (from %s)",
                    where,
                    r["depth_m"],
                    r["mode_name"],
                    ", armed" if r["armed"] else "",
                    self.server.state_path,
                )
            self.server.setup()
            if self.camera is not None and config.camera_folder:  # a stills camera: `corobot camera folder:`
                from corobot.sim.world.stills import StillsWriter

                self.camera.on_state(self.server.core.sim_state(self.server.clock.now()))
                self.stills = StillsWriter(
                    self.camera, config.camera_folder, clock=self.server.clock, every_s=config.camera_every_s
                )
                self.stills.start()
            elif self.camera is not None:
                from corobot.shared.zenoh_config import open_session

                # FaultError naming the endpoint (port taken, hub unreachable); Stopped on SIGINT while waiting
                self.session = open_session(
                    config.zenoh_listen,
                    config.zenoh_connect,
                    stop=stop,
                    connect_timeout_s=config.zenoh_connect_timeout_s,
                    network="vehicle",
                )
                # Seed the camera with the start pose so the first query already gets an image.
                self.camera.on_state(self.server.core.sim_state(self.server.clock.now()))
                self.camera.setup(self.session)
        except BaseException:
            self.shutdown()
            raise

    def _on_state(self, state: SimState) -> None:
        if self.camera is not None:
            self.camera.on_state(state)
        if self.on_state is not None:
            self.on_state(state)

    def step(self) -> None:
        assert self.server is not None, "call setup() first"
        self.server.step()

    def run(self, stop: threading.Event) -> None:
        assert self.server is not None, "call setup() first"
        self.server.run(stop)

    def shutdown(self) -> None:
        if self.stills is not None:
            self.stills.stop()
            self.stills = None
        if self.camera is not None:
            self.camera.shutdown()
        if self.session is not None:
            try:
                self.session.close()
            except Exception:
                log.debug("error closing the Zenoh session", exc_info=True)
            self.session = None
        if self.server is not None:
            self.server.shutdown()


def main(
    config: SimServerConfig,
    clock: Clock | None = None,
    on_state: Callable[[SimState], None] | None = None,
    stop: threading.Event | None = None,
) -> int:
    """Run the simulated autopilot (and, with a world, its camera) until SIGINT/SIGTERM (or ``stop`` is set)."""
    process = SimProcess(config, clock, on_state)
    started = False
    try:
        with stop_on_signals(stop) as stop:
            try:
                process.setup(stop)
                started = True
                process.run(stop)
            finally:
                process.shutdown()
    finally:
        if started:
            log.info("simulated autopilot stopped")
    return 0
