"""The link relay's configuration: preset + TOML file + flags -> one frozen :class:`RelayConfig`.

Theory of operation
-------------------
Precedence, lowest first: the preset's numbers (:data:`link.presets.PRESETS`),
the TOML file (``--config``), the command-line flags. A TOML file looks like::

    preset = "whoi-fsk0"
    mission = "dive7"
    time_scale = 10.0
    stats_period_s = 5.0
    stats_file = "out/link-stats.json"
    data_dir = "out/link"   # mission time and counters, kept across restarts
    vehicle_listen = ["tcp/0.0.0.0:7447"]
    topside_connect = ["tcp/10.0.0.2:7448"]
    connect_timeout_s = 30.0  # wall seconds a connect waits at start for its hub

    [link]                  # any ChannelConfig field, both directions
    loss_probability = 0.1
    blackouts = [[600.0, 660.0]]  # [START, END) mission seconds, finite, 0 <= START < END

    [up]                    # vehicle -> topside only (beats [link])
    range_m = 2500.0

    [queues.label_request]  # any QueueConfig field of one message class
    max_len = 4

Every key is checked against the dataclass fields and every value against its
type (:func:`shared.config.build_config`); errors are
:class:`~shared.errors.ConfigError` naming the field (``up.range_m``,
``queues.label.max_len``, ``whoi-fsk0.down.bitrate_bps``).

A flag beats the file at its own scope and below: ``--latency-s`` (both
directions) replaces ``[link]``, ``[up]`` and ``[down]`` latency *and range*
(the two are alternatives), while ``--up-latency-s`` replaces only ``[up]``'s.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Mapping

from corobot.link.channel import ChannelConfig
from corobot.link.presets import DEFAULT_QUEUES, PRESETS, preset
from corobot.link.queues import QueueConfig
from corobot.shared.config import build_config
from corobot.shared.errors import ConfigError
from corobot.shared.topics import validate_mission_id
from corobot.shared.zenoh_config import CONNECT_TIMEOUT_S, check_connect_timeout, check_endpoint

DEFAULT_PRESET = "whoi-fsk0"


def check_blackout(start: Any, end: Any, what: str = "blackout") -> tuple[float, float]:
    """A blackout window [start, end) in mission seconds: finite, 0 <= start < end; ConfigError naming ``what``."""
    try:
        start, end = float(start), float(end)
    except (TypeError, ValueError):
        raise ConfigError(what, f"expected START:END in mission seconds, got {start!r}:{end!r}") from None
    if not (math.isfinite(start) and math.isfinite(end)):
        raise ConfigError(what, f"START and END must be finite mission seconds, got {start:g}:{end:g}")
    if start < 0:
        raise ConfigError(what, f"START must be >= 0 mission seconds (the mission starts at 0), got {start:g}")
    if not end > start:
        raise ConfigError(what, f"END must be after START, got {start:g}:{end:g}")
    return start, end


def parse_blackout(text: str, what: str = "--blackout") -> tuple[float, float]:
    """``"600:660"`` -> (600.0, 660.0), checked by :func:`check_blackout`; ConfigError naming ``what``."""
    start, sep, end = str(text).partition(":")
    if not sep:
        raise ConfigError(what, f"expected START:END in mission seconds, e.g. 600:660, got {text!r}")
    try:
        interval = float(start), float(end)
    except ValueError:
        raise ConfigError(what, f"expected START:END in mission seconds, e.g. 600:660, got {text!r}") from None
    return check_blackout(*interval, what=what)


CHANNEL_FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(ChannelConfig))
_ALTERNATIVES = {"latency_s": "range_m", "range_m": "latency_s"}


# Every ChannelConfig field, optional (None = keep the preset's value). Built from
# ChannelConfig so a new channel field is configurable without touching this file.
# ``blackouts`` stays untyped here: link.presets coerces and checks it.
ChannelOverrides = dataclasses.make_dataclass(
    "ChannelOverrides",
    [
        (
            f.name,
            Any if f.name == "blackouts" else (f.type if "None" in str(f.type) else f"{f.type} | None"),
            field(default=None),
        )
        for f in dataclasses.fields(ChannelConfig)
    ],
    frozen=True,
    kw_only=True,
    namespace={"__module__": __name__, "__doc__": "ChannelConfig fields, each optional (None: keep)."},
)


@dataclass(frozen=True, kw_only=True)
class RelaySettings:
    """The TOML file's schema. Every field is optional; None means "not set here"."""

    preset: str | None = None
    mission: str | None = None
    time_scale: float | None = None
    stats_period_s: float | None = None
    stats_file: str | None = None
    data_dir: str | None = None
    exit_after_s: float | None = None
    seed: int | None = None
    vehicle_listen: tuple[str, ...] | None = None
    vehicle_connect: tuple[str, ...] | None = None
    topside_listen: tuple[str, ...] | None = None
    topside_connect: tuple[str, ...] | None = None
    connect_timeout_s: float | None = None
    link: ChannelOverrides = field(default_factory=ChannelOverrides)  # type: ignore[valid-type]
    up: ChannelOverrides = field(default_factory=ChannelOverrides)  # type: ignore[valid-type]
    down: ChannelOverrides = field(default_factory=ChannelOverrides)  # type: ignore[valid-type]
    queues: dict = field(default_factory=dict)


@dataclass(frozen=True, slots=True, kw_only=True)
class RelayConfig:
    """Everything ``corobot link`` needs, resolved and validated. Units in the names.

    ``up``: vehicle -> topside channel, ``down``: topside -> vehicle.
    ``seed``: loss seed of the whole link (both directions get independent
    streams from it), or None to use ``up.seed`` and ``down.seed``.
    ``stats_period_s``, ``exit_after_s``: mission seconds (``exit_after_s`` from the mission's start).
    ``data_dir``: where the relay keeps its mission time and counters across restarts (None: nowhere).
    """

    up: ChannelConfig
    down: ChannelConfig
    queues: Mapping[str, QueueConfig] = field(default_factory=lambda: dict(DEFAULT_QUEUES))
    preset: str | None = None
    mission_id: str = "demo"
    time_scale: float = 1.0
    stats_period_s: float = 10.0
    stats_file: str | None = None
    data_dir: str | None = None  # state across restarts: clock.json (mission time), counters.json (stats so far)
    exit_after_s: float | None = None
    seed: int | None = None
    vehicle_listen: tuple[str, ...] = ()
    vehicle_connect: tuple[str, ...] = ()
    topside_listen: tuple[str, ...] = ()
    topside_connect: tuple[str, ...] = ()
    connect_timeout_s: float = CONNECT_TIMEOUT_S  # wall seconds a *_connect waits at start for its hub
    #: Optional mission key file: drop what no receiver would accept before it costs airtime (secure_port.LinkFilter).
    key_file: str | None = None
    #: Rehearsals: on SIGUSR1, black out both directions for this many mission seconds from then (None: off).
    blackout_on_signal_s: float | None = None

    def validate(self, *, networks: tuple[str, ...] = ("vehicle", "topside")) -> None:
        """Raise :class:`ConfigError` naming the first bad field.

        ``networks``: the sides that need a Zenoh endpoint (a split link checks its own: pass ``()``).
        """
        self.up.validate()
        self.down.validate()
        for d, channel in (("up", self.up), ("down", self.down)):
            for i, (start, end) in enumerate(channel.blackouts):
                check_blackout(start, end, f"{d}.blackouts[{i}]")
        check_connect_timeout(self.connect_timeout_s)
        b = self.blackout_on_signal_s
        if b is not None and (isinstance(b, bool) or not isinstance(b, (int, float)) or not math.isfinite(b) or b <= 0):
            raise ConfigError("blackout_on_signal_s", f"must be a finite number of mission seconds > 0, got {b!r}")
        if self.up.half_duplex != self.down.half_duplex:
            raise ConfigError(
                "half_duplex", f"both directions must agree (up={self.up.half_duplex}, down={self.down.half_duplex})"
            )
        for name, q in self.queues.items():
            q.validate(f"queues.{name}.")
        try:
            validate_mission_id(self.mission_id)
        except ValueError as exc:
            raise ConfigError("mission", str(exc)) from None
        for name in ("time_scale", "stats_period_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(name, f"must be a finite number > 0, got {value!r}")
        if self.exit_after_s is not None and not self.exit_after_s >= 0:
            raise ConfigError("exit_after_s", f"must be >= 0, got {self.exit_after_s!r}")
        if self.seed is not None and (isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0):
            raise ConfigError("seed", f"must be a non-negative integer, got {self.seed!r}")
        for name in ("vehicle_listen", "vehicle_connect", "topside_listen", "topside_connect"):
            for endpoint in getattr(self, name):
                check_endpoint(endpoint, name)
        if "vehicle" in networks and not (self.vehicle_listen or self.vehicle_connect):
            raise ConfigError(
                "vehicle_listen",
                "give --vehicle-listen or --vehicle-connect: the relay needs a Zenoh endpoint on the vehicle network",
            )
        if "topside" in networks and not (self.topside_listen or self.topside_connect):
            raise ConfigError(
                "topside_listen",
                "give --topside-listen or --topside-connect: the relay needs a Zenoh endpoint on the topside network",
            )


def _split(key: str) -> tuple[str, str]:
    for prefix in ("up_", "down_"):
        if key.startswith(prefix) and key[len(prefix) :] in CHANNEL_FIELDS:
            return prefix, key[len(prefix) :]
    if key in CHANNEL_FIELDS:
        return "", key
    raise ConfigError(
        key, f"unknown channel setting (known: {', '.join(CHANNEL_FIELDS)}, each optionally prefixed up_ or down_)"
    )


def merge_channel_overrides(settings: RelaySettings, flags: Mapping[str, Any]) -> dict[str, Any]:
    """``preset()`` keyword overrides from the file's ``[link]/[up]/[down]`` and then the flags."""
    flat: dict[str, Any] = {}
    for scope, prefix in (("link", ""), ("up", "up_"), ("down", "down_")):
        table = getattr(settings, scope)
        for name in CHANNEL_FIELDS:
            value = getattr(table, name)
            if value is not None:
                flat[prefix + name] = value
    given = [(k, v) for k, v in flags.items() if v is not None]
    for key, value in sorted(given, key=lambda kv: _split(kv[0])[0] != ""):  # both-direction flags first
        prefix, name = _split(key)
        names = {name} | ({_ALTERNATIVES[name]} if name in _ALTERNATIVES else set())
        for scope in [prefix] if prefix else ["", "up_", "down_"]:
            for n in names:
                flat.pop(scope + n, None)
        flat[key] = value
    return flat


def _queues(tables: Mapping[str, Any]) -> dict[str, QueueConfig]:
    queues = dict(DEFAULT_QUEUES)
    if not isinstance(tables, Mapping):
        raise ConfigError("queues", f"expected a table of message classes, got {tables!r}")
    for name, table in tables.items():
        if name not in queues:
            raise ConfigError(f"queues.{name}", f"unknown message class (known: {', '.join(sorted(queues))})")
        if not isinstance(table, Mapping):
            raise ConfigError(f"queues.{name}", f"expected a table of QueueConfig fields, got {table!r}")
        base = {k: v for k, v in dataclasses.asdict(queues[name]).items() if v is not None}
        try:
            queues[name] = build_config(QueueConfig, overrides={**base, **table})
        except ConfigError as exc:
            raise ConfigError(f"queues.{name}.{exc.field}", exc.problem) from None
    return queues


def load_config(
    toml_path: str | None = None,
    *,
    preset_name: str | None = None,
    channel: Mapping[str, Any] | None = None,
    networks: tuple[str, ...] = ("vehicle", "topside"),
    **process: Any,
) -> RelayConfig:
    """Resolve a :class:`RelayConfig`: preset <- TOML file <- ``channel`` flags / ``process`` flags.

    ``channel``: ``preset()``-style keys (``bitrate_bps``, ``up_range_m``, ...);
    ``process``: :class:`RelayConfig` field names (``mission_id``, ``time_scale``,
    ``vehicle_listen``, ...). None values mean "not given". ``networks``: see :meth:`RelayConfig.validate`.
    """
    settings = build_config(RelaySettings, toml_path) if toml_path else RelaySettings()
    name = preset_name or settings.preset or DEFAULT_PRESET
    if name not in PRESETS:
        raise ConfigError("preset", f"unknown preset {name!r} (known: {', '.join(PRESETS)})")
    up, down = preset(name, **merge_channel_overrides(settings, channel or {}))
    from_file = {
        "mission_id": settings.mission,
        "time_scale": settings.time_scale,
        "stats_period_s": settings.stats_period_s,
        "stats_file": settings.stats_file,
        "data_dir": settings.data_dir,
        "exit_after_s": settings.exit_after_s,
        "seed": settings.seed,
        "vehicle_listen": settings.vehicle_listen,
        "vehicle_connect": settings.vehicle_connect,
        "topside_listen": settings.topside_listen,
        "topside_connect": settings.topside_connect,
        "connect_timeout_s": settings.connect_timeout_s,
    }
    known = {f.name for f in dataclasses.fields(RelayConfig)}
    for key in process:
        if key not in known:
            raise ConfigError(key, f"unknown relay setting (known: {', '.join(sorted(known))})")
    values: dict[str, Any] = {}
    for key in from_file.keys() | process.keys():
        flag = process.get(key)
        if isinstance(flag, (list, tuple)) and not flag:
            flag = None  # an empty repeatable flag means "not given"
        value = flag if flag is not None else from_file.get(key)
        if value is not None:
            values[key] = tuple(value) if isinstance(value, list) else value
    config = RelayConfig(up=up, down=down, queues=_queues(settings.queues), preset=name, **values)
    config.validate(networks=networks)
    return config
