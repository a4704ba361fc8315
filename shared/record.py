"""The mission record: what each side sent, received, saw and decided, as MCAP files Foxglove opens.

Theory of operation
-------------------
A process (the vehicle node, the topside station) owns one :class:`MissionRecorder`.
Its producer calls (:meth:`~MissionRecorder.sent`, :meth:`~MissionRecorder.received`,
:meth:`~MissionRecorder.pose`, :meth:`~MissionRecorder.camera`, :meth:`~MissionRecorder.plan`,
:meth:`~MissionRecorder.decision`, :meth:`~MissionRecorder.json`, logging records) only put a
tuple on a bounded queue: they never block, never raise, and never encode -- a full queue is a
counted drop (``counters["dropped"]``), so recording cannot slow the executive's step. One
background thread turns the tuples into Foxglove messages and writes them with foxglove-sdk's
MCAP writer, finishing a chunk every ``flush_period_s`` wall seconds: a process killed with -9
leaves a file readable up to its last chunk (:func:`read_record`), losing at most that period.
:meth:`~MissionRecorder.close` drains the queue and writes the summary (Ctrl-C, SIGTERM).

Channels (``<side>`` is ``vehicle`` or ``topside``; JSON channels carry a JSON schema):

  /<side>/out/<kind>, /<side>/in/<kind>   every message sent / received (JSON: its fields; bytes
                                           fields become ``<name>_bytes`` lengths)
  /<side>/in/<kind>/sealed                 topside only: the sealed payload exactly as received,
                                           what ``corobot replay --connect`` re-publishes
  /<side>/thumbnail                        foxglove.CompressedImage: each label request's thumbnail (WebP/JPEG)
  /vehicle/camera                          foxglove.CompressedImage: each camera image (JPEG)
  /<side>/pose                             foxglove.PoseInFrame in frame ``map`` (x east, y north, z up)
  /<side>/location                         foxglove.LocationFix, when the pose comes with latitude/longitude
  /vehicle/plan                            foxglove.PosesInFrame: the trajectory chosen this step
  /<side>/labels                           foxglove.SceneUpdate: a cube per labelled cell (the vehicle's
                                           applied labels; the labels topside sent, placed by their request)
  /vehicle/decision, /vehicle/reward_model, /vehicle/link_stats   JSON: the executive's choices
  /<side>/log                              foxglove.Log: the process's log records (INFO and up)

Each run writes a new file (``mission.mcap``, then ``mission-2.mcap``, ...; :func:`record_files`
lists them in run order), so a restart never touches what an earlier run recorded. Log times are
wall-clock nanoseconds (what Foxglove's timeline shows); mission seconds are in each payload.

foxglove is imported only when a recorder starts, so ``shared`` stays light to import.
"""

from __future__ import annotations

import contextlib
import enum
import json
import logging
import math
import queue
import re
import threading
import time
from pathlib import Path
from typing import Any, Callable, NamedTuple

__all__ = [
    "MissionRecorder",
    "NullRecorder",
    "RecordLogHandler",
    "claim_data_folder",
    "json_schema",
    "message_json",
    "read_record",
    "record_files",
    "next_record_path",
    "start_recording",
    "MAP_FRAME",
]

log = logging.getLogger(__name__)

MAP_FRAME = "map"  # ENU: x east, y north, z up (Foxglove's 3D panel convention)
_WIRE_JSON: dict[str, dict[str, Any]] = {
    "uint": {"type": "integer"},
    "f64": {"type": "number"},
    "f32": {"type": "number"},
    "str": {"type": "string"},
    "bool": {"type": "boolean"},
    "type_tag": {"type": "string"},
    "f32_array": {"type": "array", "items": {"type": "number"}},
}
_RECORD_NAME = re.compile(r"^mission(?:-(\d+))?\.mcap$")


# ----------------------------------------------------------------- pure parts
def message_json(msg: Any) -> dict:
    """A message's fields as JSON values: enums by value, tuples as lists, bytes as ``<name>_bytes``."""
    from corobot.shared.messages import field_specs

    out: dict[str, Any] = {}
    for spec in field_specs(type(msg)):
        value = getattr(msg, spec.name)
        if spec.wire == "bin":
            out[f"{spec.name}_bytes"] = len(value)
        elif isinstance(value, enum.Enum):
            out[spec.name] = value.value
        elif isinstance(value, tuple):
            out[spec.name] = list(value)
        else:
            out[spec.name] = value
    return out


def json_schema(cls: type) -> dict:
    """The JSON schema (draft 2020-12) of :func:`message_json`'s output for message type ``cls``."""
    from corobot.shared.messages import field_specs

    props: dict[str, Any] = {}
    required = []
    for spec in field_specs(cls):
        prop: dict[str, Any]
        if spec.wire == "bin":
            name, prop = f"{spec.name}_bytes", {"type": "integer", "description": f"length of {spec.name}"}
        elif spec.wire == "enum":
            name, prop = spec.name, {"type": "string", "enum": [e.value for e in spec.enum or ()]}
        else:
            name, prop = spec.name, dict(_WIRE_JSON[spec.wire])
        if spec.optional:
            prop = {"anyOf": [prop, {"type": "null"}]}
        else:
            required.append(name)
        props[name] = prop
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": f"corobot.{cls.__name__}",
        "type": "object",
        "properties": props,
        "required": required,
        "additionalProperties": False,
    }


def _run_number(path: Path) -> int:
    m = _RECORD_NAME.match(path.name)
    return int(m.group(1) or 1) if m else 0


def record_files(folder) -> list[Path]:
    """The mission records in ``folder``, in run order (mission.mcap, mission-2.mcap, ...)."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    return sorted((p for p in folder.iterdir() if _run_number(p) and p.is_file()), key=_run_number)


def next_record_path(folder) -> Path:
    """Where this run records: ``mission.mcap`` in a new folder, else one past the last run's number."""
    existing = record_files(folder)
    n = _run_number(existing[-1]) + 1 if existing else 1
    return Path(folder) / ("mission.mcap" if n == 1 else f"mission-{n}.mcap")


class RecordedMessage(NamedTuple):
    topic: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str
    metadata: dict
    log_time_ns: int
    data: bytes


def read_record(path) -> tuple[list[RecordedMessage], bool]:
    """(messages in file order, truncated?) of one MCAP file: a file cut short (a crash, a kill -9)
    is read up to its last complete chunk, and ``truncated`` says so."""
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    schemas, channels, out = {}, {}, []
    truncated = False
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message) and record.channel_id in channels:
                    ch = channels[record.channel_id]
                    s = schemas.get(ch.schema_id)
                    out.append(
                        RecordedMessage(
                            ch.topic,
                            s.name if s else "",
                            s.encoding if s else "",
                            bytes(s.data) if s else b"",
                            ch.message_encoding,
                            dict(ch.metadata),
                            record.log_time,
                            bytes(record.data),
                        )
                    )
        except Exception:  # noqa: BLE001 - McapError, a bad chunk's decompression, struct errors: a file
            truncated = True  # from outside never raises out of here; what was read before stays
    return out, truncated


def claim_data_folder(folder, mission_id: str, flag: str = "--data", *, mark: bool = True) -> Path:
    """Make ``folder`` and mark it as ``mission_id``'s (``mission-id.json``); ConfigError (one line)
    if it was already marked for another mission, so one mission's station never reloads another's
    requests and labels. ``mark=False`` only checks (nothing is written)."""
    from corobot.shared.errors import ConfigError

    folder = Path(folder)
    marker = folder / "mission-id.json"
    try:
        recorded = json.loads(marker.read_text()).get("mission_id") if marker.exists() else None
    except (OSError, ValueError, AttributeError):
        recorded = None  # unreadable marker: rewritten below
    if recorded is not None and recorded != mission_id:
        raise ConfigError(
            flag,
            f"{folder} holds mission {recorded!r}, not {mission_id!r}: give a new {flag} "
            f"folder (or --mission {recorded} to resume it)",
        )
    if not mark:
        return folder
    folder.mkdir(parents=True, exist_ok=True)
    if recorded is None:
        marker.write_text(json.dumps({"mission_id": mission_id}) + "\n")
    return folder


# --------------------------------------------------------------- the recorder
class MissionRecorder:
    """Records one process's side of a mission to ``<folder>/mission[-N].mcap`` (module docstring).

    ``side``: "vehicle" or "topside" (the topic prefix). ``wall_ns``: the wall clock of log times.
    """

    def __init__(
        self,
        folder,
        *,
        side: str,
        mission_id: str,
        max_queued: int = 8192,
        max_queued_images: int = 64,
        flush_period_s: float = 1.0,
        wall_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        self.folder = Path(folder)
        self.side = side
        self.mission_id = mission_id
        self.flush_period_s = flush_period_s
        self.max_queued_images = max_queued_images
        self._image_slots = threading.Semaphore(max_queued_images)  # camera images the queue may hold
        self._wall_ns = wall_ns
        self._queue: queue.Queue = queue.Queue(maxsize=max_queued)
        self._thread: threading.Thread | None = None
        self.path: Path | None = None
        self.counters = dict(queued=0, written=0, dropped=0, errors=0)
        self._asked_at: dict[int, tuple[float, float]] = {}  # image id -> (north, east) of its label request

    # -- lifecycle
    def start(self) -> Path:
        """Open this run's file and start the writer thread; returns the file's path."""
        import foxglove

        self.folder.mkdir(parents=True, exist_ok=True)
        self.path = next_record_path(self.folder)
        self._context = foxglove.Context()
        try:
            self._writer = foxglove.open_mcap(self.path, context=self._context)
        except Exception as exc:  # noqa: BLE001 - the SDK's own error types: one line, before the mission starts
            from corobot.shared.errors import FaultError

            raise FaultError(
                f"cannot write the mission record {self.path}: {exc} (--no-record runs without one)"
            ) from None
        self._writer.write_metadata("corobot", {"mission_id": self.mission_id, "side": self.side})
        self._channels: dict[str, Any] = {}
        self._thread = threading.Thread(target=self._run, name=f"record-{self.side}", daemon=True)
        self._thread.start()
        return self.path

    def flush(self, timeout_s: float = 10.0) -> bool:
        """Write everything queued so far and finish the chunk; True once done (False on timeout)."""
        done = threading.Event()
        self._put(("flush", done), force=True)
        return done.wait(timeout_s)

    def close(self) -> None:
        """Write what is queued, finish the file (summary, footer). Idempotent."""
        if self._thread is None:
            return
        self._put(("stop",), force=True)
        self._thread.join(timeout=30)
        self._thread = None
        try:
            self._writer.close()
        except Exception as exc:  # noqa: BLE001 - the record is best effort; the mission is not
            log.warning("mission record %s not closed cleanly: %s", self.path, exc)
        if self.counters["dropped"] or self.counters["errors"]:
            log.warning(
                "mission record %s: %d items dropped (queue full), %d not written (errors)",
                self.path,
                self.counters["dropped"],
                self.counters["errors"],
            )

    # -- producer side: cheap, never blocks, never raises
    def _put(self, item: tuple, force: bool = False) -> bool:
        if self._thread is None and not force:
            return False
        try:
            if force:
                self._queue.put(item, timeout=10)
            else:
                self._queue.put_nowait(item)
            self.counters["queued"] += 1
            return True
        except queue.Full:
            self.counters["dropped"] += 1
            return False

    def sent(self, msg) -> None:
        """A message this side published towards the other side."""
        self._put(("msg", self._wall_ns(), "out", msg, None))

    def received(self, msg, sealed: bytes | None = None) -> None:
        """A message received from the other side (``sealed``: its payload as received, kept for replay)."""
        self._put(("msg", self._wall_ns(), "in", msg, sealed))

    def received_bytes(self, data: bytes, sealed: bytes | None = None) -> None:
        """A received message as verified codec bytes (decoded on the writer thread)."""
        self._put(("bytes", self._wall_ns(), data, sealed))

    def pose(
        self,
        *,
        north_m: float,
        east_m: float,
        depth_m: float,
        heading_rad: float,
        lat_deg: float | None = None,
        lon_deg: float | None = None,
    ) -> None:
        """The vehicle's pose (NED metres, compass heading); with ``lat_deg``/``lon_deg`` also a LocationFix."""
        self._put(("pose", self._wall_ns(), north_m, east_m, depth_m, heading_rad, lat_deg, lon_deg))

    def camera(self, image_id: int, rgb, stamp_s: float) -> None:
        """A camera image (H x W x 3 uint8, not modified afterwards): JPEG-encoded on the writer thread.

        At most ``max_queued_images`` wait at once (a dropped one is counted): the queue holds references
        to the images, so its memory stays bounded by images, not only by items."""
        if not self._image_slots.acquire(blocking=False):
            self.counters["dropped"] += 1
            return
        if not self._put(("camera", self._wall_ns(), image_id, rgb, stamp_s)):
            self._image_slots.release()

    def plan(self, waypoints_ne_m) -> None:
        """The chosen trajectory, (L, 2) (north_m, east_m) rows (not modified afterwards)."""
        self._put(("plan", self._wall_ns(), waypoints_ne_m))

    def label_at(self, image_id: int, *, north_m: float, east_m: float, interesting: bool) -> None:
        """A label known for the image taken at (north_m, east_m): shown as a coloured cube."""
        self._put(("label_at", self._wall_ns(), image_id, north_m, east_m, interesting))

    def json(self, name: str, record: dict) -> None:
        """A JSON record on ``/<side>/<name>`` (decision, reward_model, link_stats)."""
        self._put(("json", self._wall_ns(), name, record))

    def log_record(self, level: int, name: str, text: str) -> None:
        self._put(("log", self._wall_ns(), level, name, text))

    # -- writer thread
    def _run(self) -> None:
        next_flush = time.monotonic() + self.flush_period_s
        while True:
            try:
                item = self._queue.get(timeout=max(0.01, next_flush - time.monotonic()))
            except queue.Empty:
                item = ("tick",)
            if item[0] == "stop":
                return
            if item[0] not in ("tick", "flush"):
                try:
                    getattr(self, f"_write_{item[0]}")(*item[1:])
                    self.counters["written"] += 1
                except Exception as exc:  # noqa: BLE001 - one bad item must not end the record
                    self.counters["errors"] += 1
                    if self.counters["errors"] == 1:
                        log.warning(
                            "mission record: cannot write a %s item (%s); further errors only counted", item[0], exc
                        )
            if item[0] == "flush" or time.monotonic() >= next_flush:
                next_flush = time.monotonic() + self.flush_period_s
                try:
                    self._writer.flush()  # a finished chunk survives a crash
                except Exception:  # noqa: BLE001
                    self.counters["errors"] += 1
                if item[0] == "flush":
                    item[1].set()

    def _channel(self, topic: str, make: Callable[[], Any]):
        ch = self._channels.get(topic)
        if ch is None:
            ch = self._channels[topic] = make()
        return ch

    def _json_channel(self, topic: str, schema: dict | None, metadata: dict | None = None):
        import foxglove

        return self._channel(
            topic,
            lambda: foxglove.Channel(
                topic, schema=schema or {"type": "object"}, context=self._context, metadata=metadata
            ),
        )

    def _typed(self, topic: str, name: str):
        from foxglove import channels

        return self._channel(topic, lambda: getattr(channels, name)(topic, context=self._context))

    def _write_msg(self, t_ns: int, direction: str, msg, sealed: bytes | None) -> None:
        import foxglove

        from corobot.shared.topics import kind_of

        kind = kind_of(msg).value
        topic = f"/{self.side}/{direction}/{kind}"
        self._json_channel(topic, json_schema(type(msg))).log(message_json(msg), log_time=t_ns)
        if sealed is not None:
            sealed_topic = f"{topic}/sealed"
            self._channel(
                sealed_topic,
                lambda: foxglove.Channel(
                    sealed_topic,
                    message_encoding="corobot-sealed",
                    schema=_SEALED_SCHEMA(),
                    context=self._context,
                    metadata={"mission_id": self.mission_id, "kind": kind},
                ),
            ).log(bytes(sealed), log_time=t_ns)
        jpeg = getattr(msg, "jpeg", None)
        if jpeg:
            self._write_image(f"/{self.side}/thumbnail", t_ns, jpeg, msg.stamp_s)
            self._asked_at[msg.image_id] = (msg.north_m, msg.east_m)
        if type(msg).__name__ == "Label" and direction == "out" and msg.image_id in self._asked_at:
            north_m, east_m = self._asked_at[msg.image_id]  # topside knows where from the request
            self._write_label_at(t_ns, msg.image_id, north_m, east_m, msg.interesting)
        if type(msg).__name__ == "Telemetry" and self.side != "vehicle":
            self._write_pose(t_ns, msg.north_m, msg.east_m, msg.depth_m, msg.heading_rad)

    def _write_bytes(self, t_ns: int, data: bytes, sealed: bytes | None) -> None:
        from corobot.shared.codec import decode

        self._write_msg(t_ns, "in", decode(data), sealed)

    def _write_image(self, topic: str, t_ns: int, jpeg: bytes, stamp_s: float) -> None:
        from foxglove.messages import CompressedImage

        self._typed(topic, "CompressedImageChannel").log(
            CompressedImage(
                timestamp=_stamp(t_ns),
                frame_id="camera",
                data=bytes(jpeg),
                format="webp" if jpeg[:4] == b"RIFF" else "jpeg",
            ),  # the thumbnail codec's choice
            log_time=t_ns,
        )

    def _write_camera(self, t_ns: int, image_id: int, rgb, stamp_s: float) -> None:
        import io

        from PIL import Image

        self._image_slots.release()
        buf = io.BytesIO()
        Image.fromarray(rgb).save(buf, format="JPEG", quality=85)
        self._write_image(f"/{self.side}/camera", t_ns, buf.getvalue(), stamp_s)

    def _write_pose(
        self,
        t_ns: int,
        north_m: float,
        east_m: float,
        depth_m: float,
        heading_rad: float,
        lat_deg: float | None = None,
        lon_deg: float | None = None,
    ) -> None:
        from foxglove.messages import LocationFix, PoseInFrame

        self._typed(f"/{self.side}/pose", "PoseInFrameChannel").log(
            PoseInFrame(timestamp=_stamp(t_ns), frame_id=MAP_FRAME, pose=_pose(north_m, east_m, depth_m, heading_rad)),
            log_time=t_ns,
        )
        if lat_deg is not None and lon_deg is not None:  # Foxglove's Map panel
            self._typed(f"/{self.side}/location", "LocationFixChannel").log(
                LocationFix(
                    timestamp=_stamp(t_ns),
                    frame_id=MAP_FRAME,
                    latitude=float(lat_deg),
                    longitude=float(lon_deg),
                    altitude=-float(depth_m),
                ),
                log_time=t_ns,
            )

    def _write_plan(self, t_ns: int, waypoints) -> None:
        from foxglove.messages import PosesInFrame

        self._typed(f"/{self.side}/plan", "PosesInFrameChannel").log(
            PosesInFrame(
                timestamp=_stamp(t_ns), frame_id=MAP_FRAME, poses=[_pose(n, e, 0.0, 0.0) for n, e in waypoints]
            ),
            log_time=t_ns,
        )

    def _write_label_at(self, t_ns: int, image_id: int, north_m: float, east_m: float, interesting: bool) -> None:
        from foxglove.messages import Color, CubePrimitive, Pose, Quaternion, SceneEntity, SceneUpdate, Vector3

        # one entity per labelled image: Foxglove keeps an entity until its id is replaced or deleted, so
        # each update carries one cube (re-sending every label each time grew with the mission)
        cube = CubePrimitive(
            pose=Pose(position=Vector3(x=east_m, y=north_m, z=0.0), orientation=Quaternion(w=1.0)),
            size=Vector3(x=1.0, y=1.0, z=0.2),
            color=Color(r=0.1, g=0.7, b=0.2, a=0.9) if interesting else Color(r=0.8, g=0.1, b=0.1, a=0.9),
        )
        self._typed(f"/{self.side}/labels", "SceneUpdateChannel").log(
            SceneUpdate(
                entities=[SceneEntity(timestamp=_stamp(t_ns), frame_id=MAP_FRAME, id=f"label-{image_id}", cubes=[cube])]
            ),
            log_time=t_ns,
        )

    def _write_json(self, t_ns: int, name: str, record: dict) -> None:
        self._json_channel(f"/{self.side}/{name}", {"title": f"corobot.{name}", "type": "object"}).log(
            record, log_time=t_ns
        )

    def _write_log(self, t_ns: int, level: int, name: str, text: str) -> None:
        from foxglove.messages import Log, LogLevel

        lv = (
            LogLevel.Error
            if level >= logging.ERROR
            else LogLevel.Warning
            if level >= logging.WARNING
            else LogLevel.Info
        )
        self._typed(f"/{self.side}/log", "LogChannel").log(
            Log(timestamp=_stamp(t_ns), level=lv, message=text, name=name), log_time=t_ns
        )


class NullRecorder:
    """Recording off (``--no-record``): every producer call does nothing."""

    counters: dict = {}
    path = None

    def __getattr__(self, name: str):
        return _nothing


def _nothing(*args, **kwargs) -> None:
    return None


@contextlib.contextmanager
def start_recording(enabled: bool, folder, side: str, mission_id: str):
    """``with start_recording(...) as recorder``: a started :class:`MissionRecorder` that also records
    the process's log (INFO and up), closed on exit; a :class:`NullRecorder` if not ``enabled``.
    Either way ``folder`` is claimed for ``mission_id`` first (:func:`claim_data_folder`)."""
    claim_data_folder(folder, mission_id)
    if not enabled:
        yield NullRecorder()
        return
    recorder = MissionRecorder(folder, side=side, mission_id=mission_id)
    log.info("recording the mission to %s", recorder.start())
    handler = RecordLogHandler(recorder)
    root = logging.getLogger()
    root.addHandler(handler)
    try:
        yield recorder
    finally:
        root.removeHandler(handler)
        recorder.close()


class RecordLogHandler(logging.Handler):
    """Copies the process's log records (INFO and up) onto the recorder's ``/<side>/log`` channel."""

    def __init__(self, recorder: MissionRecorder, level: int = logging.INFO) -> None:
        super().__init__(level)
        self.recorder = recorder

    def emit(self, record: logging.LogRecord) -> None:
        if record.name.startswith(("foxglove", __name__)):
            return  # never record the recorder's own complaints (a full queue would feed itself)
        if getattr(record, "console_only", False):
            return  # the console's login link (its token): console only, never a file (shared/logs.py)
        try:
            self.recorder.log_record(record.levelno, record.name, record.getMessage())
        except Exception:  # noqa: BLE001
            self.handleError(record)


def _SEALED_SCHEMA():  # noqa: N802 - a constant, made lazily (foxglove is imported late)
    import foxglove

    return foxglove.Schema(
        name="corobot.Sealed",
        encoding="text",
        data=b"a payload as it crossed the link: the 13-byte authentication envelope "
        b"(shared/auth.py) around the msgpack codec bytes (shared/codec.py)",
    )


def _stamp(t_ns: int):
    from foxglove.messages import Timestamp

    return Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)


def _pose(north_m: float, east_m: float, depth_m: float, heading_rad: float):
    """A foxglove Pose in the ENU map frame from NED position and compass heading (0 = north, cw)."""
    from foxglove.messages import Pose, Quaternion, Vector3

    yaw = math.pi / 2 - heading_rad  # ENU yaw is counter-clockwise from east
    return Pose(
        position=Vector3(x=float(east_m), y=float(north_m), z=-float(depth_m)),
        orientation=Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
    )
