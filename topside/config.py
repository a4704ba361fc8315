"""The topside station's configuration: :class:`StationConfig` and scripted operator commands.

Theory of operation: a frozen dataclass with defaults and units (mission
seconds: ``--time-scale`` applies), read from TOML and flags by
``topside/cli.py`` and checked by :meth:`StationConfig.validate`, which raises
:class:`~shared.errors.ConfigError` naming the bad field. Pure: nothing here
opens a file or a session.

Scripted commands (``--command-at T:COMMAND[=SELECTOR]``) are parsed into
:class:`ScheduledCommand`; :func:`parse_command` is the one reading of a
command word, shared with ``corobot command``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from corobot.shared import topics
from corobot.shared.config import non_negative, positive, probability
from corobot.shared.errors import ConfigError
from corobot.shared.messages import KNOWN_SELECTORS, CommandKind, check_name
from corobot.shared.zenoh_config import check_endpoint
from corobot.topside.operators import DELAY_DISTS, OperatorSpec, parse_operator_kinds

__all__ = ["ScheduledCommand", "StationConfig", "parse_command", "parse_command_at"]


@dataclass(frozen=True, slots=True)
class ScheduledCommand:
    """A command the station publishes by itself at mission time ``at_s`` (rehearsals)."""

    at_s: float
    command: CommandKind
    selector: str | None = None

    def spec(self) -> str:
        return f"{self.at_s:g}:{self.command.value}" + (f"={self.selector}" if self.selector else "")


_COMMAND_WORDS = {
    "start": CommandKind.START,
    "pause": CommandKind.PAUSE,
    "resume": CommandKind.RESUME,
    "abort": CommandKind.ABORT,
    "set-selector": CommandKind.SET_SELECTOR,
    "set_selector": CommandKind.SET_SELECTOR,
}


def parse_command(word: str, selector: str | None, field: str = "command") -> tuple[CommandKind, str | None]:
    """``("set-selector", "regret")`` -> ``(SET_SELECTOR, "regret")``; ConfigError naming ``field``."""
    kind = _COMMAND_WORDS.get(word.strip().lower())
    if kind is None:
        raise ConfigError(field, f"unknown command {word!r} (known: start, pause, resume, abort, set-selector)")
    if kind is CommandKind.SET_SELECTOR:
        if not selector:
            raise ConfigError(field, f"set-selector needs a selector name (known: {', '.join(KNOWN_SELECTORS)})")
        if selector not in KNOWN_SELECTORS:
            raise ConfigError(field, f"unknown selector {selector!r} (known: {', '.join(KNOWN_SELECTORS)})")
    elif selector:
        raise ConfigError(field, f"only set-selector takes a selector, got {word}={selector}")
    return kind, selector or None


def parse_command_at(text: str, field: str = "command_at") -> ScheduledCommand:
    """``"T:COMMAND[=SELECTOR]"`` (T in mission seconds) -> ScheduledCommand; ConfigError naming ``field``."""
    at, sep, rest = str(text).partition(":")
    if not sep:
        raise ConfigError(
            field, f"expected T:COMMAND[=SELECTOR] like 30:start or 600:set-selector=regret, got {text!r}"
        )
    try:
        at_s = float(at)
    except ValueError:
        raise ConfigError(field, f"{text!r}: time {at!r} is not a number of mission seconds") from None
    if not (math.isfinite(at_s) and at_s >= 0):
        raise ConfigError(field, f"{text!r}: time must be >= 0 mission seconds")
    word, _, selector = rest.partition("=")
    kind, sel = parse_command(word, selector or None, field)
    return ScheduledCommand(at_s, kind, sel)


@dataclass(frozen=True, slots=True, kw_only=True)
class StationConfig:
    """Everything ``corobot topside`` needs. Times are mission seconds (``--time-scale`` applies)."""

    mission: str = "demo"
    data_dir: str = "topside-data"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    connect_timeout_s: float = 30.0  # wall seconds a connect waits at start for its hub
    time_scale: float = 1.0
    node: str = "topside"
    #: Backend: oracle, noisy, slow, intermittent (combinable: noisy+slow), manual (terminal prompt)
    #: or web (a labelling page at http://web_host:web_port/).
    operator: str = "oracle"
    world: str | None = None  # .npz with key "interest", bool (nx, ny)
    operator_seed: int = 0
    epsilon: float = 0.1  # noisy: probability of flipping an answer
    delay_s: float = 30.0  # slow: mean answer delay, s
    delay_dist: str = "exponential"  # slow: exponential | lognormal | fixed
    delay_sigma: float = 0.5  # slow, lognormal: sigma of the underlying normal
    present_s: float = 600.0  # intermittent: length of each present period, s
    absent_s: float = 300.0  # intermittent: length of each absent period, s
    examples: str | None = None  # image: .npz of example images per texture (sim.world.examples)
    refinement_bytes: int = 1000  # bytes the station asks per "more detail" refinement layer
    web_host: str = "127.0.0.1"  # web: address the labelling page listens on
    web_port: int = 8080  # web: TCP port of the page; 0 picks a free one (logged)
    brief: str = ""  # web: one line on the console saying what counts as interesting
    undo_grace_s: float = 5.0  # web: wall seconds a label is held (undo possible) before it is sent
    label_resend_s: float = 120.0  # first resend of an unacked Label after this, s
    label_resend_max_s: float = 1920.0  # backoff cap, s
    heartbeat_period_s: float = 1.0
    status_period_s: float = 60.0
    log_every_s: float = 10.0  # malformed-payload warnings at most this often, s
    command_at: tuple[str, ...] = ()  # scripted commands "T:COMMAND[=SELECTOR]"
    command_resend_s: float = 30.0
    command_max_attempts: int = 5
    exit_after_s: float | None = None
    #: Mission key file (``corobot keygen``): every message to and from the vehicle is authenticated.
    key_file: str | None = None
    #: Run without a key: no authentication; anyone on the network can answer for the vehicle.
    insecure: bool = False
    #: Another station's ``run.json`` to join at this data folder's first start (view a recording of that run
    #: replayed with ``corobot replay --connect``); None: a new run id of its own (shared/secure_port.py).
    join_run: str | None = None

    def validate(self) -> None:
        try:
            topics.validate_mission_id(self.mission)
        except ValueError as exc:
            raise ConfigError("mission", str(exc)) from None
        if not self.data_dir:
            raise ConfigError("data_dir", "must not be empty")
        for i, e in enumerate(self.listen):
            check_endpoint(e, f"listen[{i}]")
        for i, e in enumerate(self.connect):
            check_endpoint(e, f"connect[{i}]")
        from corobot.shared.zenoh_config import check_connect_timeout

        check_connect_timeout(self.connect_timeout_s)
        try:
            check_name(self.node)
        except ValueError as exc:
            raise ConfigError("node", str(exc)) from None
        parse_operator_kinds(self.operator)
        if self.delay_dist not in DELAY_DISTS:
            raise ConfigError("delay_dist", f"must be one of {', '.join(DELAY_DISTS)}, got {self.delay_dist!r}")
        positive("time_scale", self.time_scale)
        probability("epsilon", self.epsilon)
        non_negative("delay_s", self.delay_s)
        positive("delay_sigma", self.delay_sigma)
        positive("present_s", self.present_s)
        non_negative("absent_s", self.absent_s)
        if not isinstance(self.web_host, str) or not self.web_host.strip():
            raise ConfigError("web_host", f"must be a host name or address, got {self.web_host!r}")
        if isinstance(self.web_port, bool) or not isinstance(self.web_port, int) or not 0 <= self.web_port <= 65535:
            raise ConfigError(
                "web_port", f"must be an integer port in 0..65535 (0 picks a free one), got {self.web_port!r}"
            )
        if (
            isinstance(self.refinement_bytes, bool)
            or not isinstance(self.refinement_bytes, int)
            or not 64 <= self.refinement_bytes <= 65536
        ):
            raise ConfigError(
                "refinement_bytes", f"must be a whole number of bytes in 64..65536, got {self.refinement_bytes!r}"
            )
        positive("label_resend_s", self.label_resend_s)
        positive("label_resend_max_s", self.label_resend_max_s)
        if self.label_resend_max_s < self.label_resend_s:
            raise ConfigError(
                "label_resend_max_s",
                f"must be >= label_resend_s ({self.label_resend_s}), got {self.label_resend_max_s}",
            )
        positive("heartbeat_period_s", self.heartbeat_period_s)
        positive("status_period_s", self.status_period_s)
        non_negative("log_every_s", self.log_every_s)
        positive("command_resend_s", self.command_resend_s)
        if self.command_max_attempts < 1:
            raise ConfigError("command_max_attempts", f"must be >= 1, got {self.command_max_attempts}")
        if self.operator_seed < 0:
            raise ConfigError("operator_seed", f"must be >= 0, got {self.operator_seed}")
        if self.exit_after_s is not None:
            positive("exit_after_s", self.exit_after_s)
        if self.key_file is not None and (not isinstance(self.key_file, str) or not self.key_file.strip()):
            raise ConfigError("key_file", f"must be the path of a mission key file, got {self.key_file!r}")
        if self.join_run is not None and (not isinstance(self.join_run, str) or not Path(self.join_run).is_file()):
            raise ConfigError("join_run", f"must be the run.json of a station's data folder, got {self.join_run!r}")
        if not isinstance(self.insecure, bool):
            raise ConfigError("insecure", f"must be true or false, got {self.insecure!r}")
        self.scheduled_commands()

    def scheduled_commands(self) -> tuple[ScheduledCommand, ...]:
        return tuple(parse_command_at(t, f"command_at[{i}]") for i, t in enumerate(self.command_at))

    def operator_spec(self) -> OperatorSpec:
        return OperatorSpec(
            kinds=parse_operator_kinds(self.operator),
            world=self.world,
            seed=self.operator_seed,
            epsilon=self.epsilon,
            delay_s=self.delay_s,
            delay_dist=self.delay_dist,
            delay_sigma=self.delay_sigma,
            present_s=self.present_s,
            absent_s=self.absent_s,
            images_dir=str(Path(self.data_dir) / "images"),
            examples=self.examples,
            web_host=self.web_host,
            web_port=self.web_port,
        )
