"""Configuration of one side of the split link: the relay's settings plus the side, the modem and its driver.

``corobot link --side vehicle --modem serial:/dev/ttyUSB0 --baud 19200 --driver micromodem --connect ...``
resolves, through the relay's own loader (:func:`link.relay_config.load_config`: preset <- TOML <- flags),
to a :class:`SplitConfig`: ``link`` holds the channel, queues, mission, stats, data folder and this side's
Zenoh endpoints (in ``<side>_listen``/``<side>_connect``); the rest says where the modem is.

``modem`` is ``serial:PATH`` (a device such as ``/dev/ttyUSB0`` or a pty) or any pyserial URL
(``socket://host:port``, ``rfc2217://host:port``, ``loop://``). A split link runs in wall time: real
modems cannot be sped up, so ``time_scale`` must be 1.
"""

from __future__ import annotations

from dataclasses import dataclass

from corobot.link.relay_config import RelayConfig
from corobot.link.simulator import SIDES
from corobot.shared.errors import ConfigError

DEFAULT_BAUD = 19200
BAUDS = (1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400)


@dataclass(frozen=True, slots=True, kw_only=True)
class SplitConfig:
    """One side of the split link, resolved and validated."""

    link: RelayConfig
    side: str
    modem: str
    baud: int = DEFAULT_BAUD
    driver: str = "transparent"
    # the modem transcript (link/transcript.py): None = <data>/modem-transcript.jsonl with --data (else off),
    # "none" = off, else the file
    transcript: str | None = None
    transcript_max_bytes: int = 8 * 1024 * 1024
    record: bool = False  # a mission record (MCAP) in the data folder, the transcript on /link-<side>/modem

    @property
    def transcript_path(self) -> str | None:
        """Where the transcript goes, or None (off)."""
        if self.transcript == "none":
            return None
        if self.transcript:
            return self.transcript
        if self.link.data_dir:
            from pathlib import Path

            from corobot.link.transcript import FILE_NAME

            return str(Path(self.link.data_dir) / FILE_NAME)
        return None

    @property
    def listen(self) -> tuple[str, ...]:
        return getattr(self.link, f"{self.side}_listen")

    @property
    def connect(self) -> tuple[str, ...]:
        return getattr(self.link, f"{self.side}_connect")

    @property
    def port_url(self) -> str:
        """What :func:`serial.serial_for_url` opens."""
        return self.modem[len("serial:") :] if self.modem.startswith("serial:") else self.modem

    def validate(self) -> None:
        """Raise :class:`ConfigError` naming the first bad field (the relay fields included)."""
        from corobot.link.modems import DRIVERS

        if self.side not in SIDES:
            raise ConfigError("--side", f"must be one of {', '.join(SIDES)}, got {self.side!r}")
        if not self.modem or not self.port_url:
            raise ConfigError("--modem", "give the modem's serial port, e.g. serial:/dev/ttyUSB0")
        if isinstance(self.baud, bool) or not isinstance(self.baud, int) or self.baud not in BAUDS:
            raise ConfigError("--baud", f"must be one of {', '.join(map(str, BAUDS))}, got {self.baud!r}")
        if self.driver not in DRIVERS:
            raise ConfigError("--driver", f"unknown modem driver {self.driver!r} (known: {', '.join(DRIVERS)})")
        if self.link.time_scale != 1.0:
            raise ConfigError(
                "--time-scale",
                f"a split link runs in wall time (real modems cannot be sped "
                f"up): must be 1, got {self.link.time_scale:g}",
            )
        other = SIDES[1 - SIDES.index(self.side)]
        if getattr(self.link, f"{other}_listen") or getattr(self.link, f"{other}_connect"):
            raise ConfigError(
                f"--{other}-connect",
                f"a {self.side}-side split link joins only the {self.side} "
                f"network: use --listen/--connect (the {other} network is across the water)",
            )
        if not (self.listen or self.connect):
            raise ConfigError(
                "--connect",
                f"give --listen or --connect: the split link needs a Zenoh endpoint on the {self.side} network",
            )
        if self.transcript is not None and not self.transcript.strip():
            raise ConfigError("--transcript", "give a file, or none to keep no transcript")
        if isinstance(self.transcript_max_bytes, bool) or not 1024 <= self.transcript_max_bytes <= 2**40:
            raise ConfigError(
                "--transcript-max-mb", f"must be between 0.001 and 10^6 MB, got {self.transcript_max_bytes / 2**20:g}"
            )
        if self.record and not self.link.data_dir:
            raise ConfigError("--record", "a split side's mission record goes into its data folder: give --data")
