"""Small helpers every CLI module shares: list parsing, folder checks and error reporting.

Kept free of heavy imports so ``corobot --help`` stays instant.
"""

from __future__ import annotations

import argparse


def comma_list(kind=str):
    """argparse type: 'a,b,c' -> tuple of ``kind``; names the bad item on error."""

    def parse(text: str):
        items = [t.strip() for t in text.split(",") if t.strip()]
        if not items:
            raise argparse.ArgumentTypeError("expected a comma-separated list")
        try:
            return tuple(kind(t) for t in items)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a comma-separated list of {kind.__name__}, got {text!r}")

    return parse


def one_of(names):
    """A :func:`comma_list` kind: one of ``names`` (``comma_list(one_of(("a", "b")))``), else its error."""

    def name(text: str) -> str:
        if text not in names:
            raise ValueError(text)
        return text

    name.__name__ = " / ".join(names)  # comma_list's error names the allowed values
    return name


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {value}")
    return value


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {value}")
    return value


def ensure_dir(path, what: str):
    """Create folder ``path`` (and its parents) and return it as a Path; ConfigError naming ``what`` if it cannot be.

    ``what`` is the flag or setting that named it (``--data``, ``--out``).
    """
    from pathlib import Path

    from corobot.shared.errors import ConfigError

    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ConfigError(what, f"{path} is a file, not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except NotADirectoryError:
        raise ConfigError(what, f"cannot create folder {path}: part of that path is a file") from None
    except OSError as exc:
        raise ConfigError(what, f"cannot create folder {path}: {exc.strerror or exc}") from None
    return path


def check_dir_creatable(path, what: str):
    """ConfigError naming ``what`` if folder ``path`` could not be made (it, or an ancestor, is a file);
    writes nothing."""
    from pathlib import Path

    from corobot.shared.errors import ConfigError

    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ConfigError(what, f"{path} is a file, not a folder")
    for parent in path.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise ConfigError(what, f"cannot create folder {path}: {parent} is a file")
            break
    return path


#: The environment variable a MAVLink 2 signing key may come from (never the command line).
SIGNING_KEY_ENV = "COROBOT_MAVLINK_SIGNING_KEY"


def add_signing_key_arguments(parser) -> None:
    """``--signing-key-file FILE`` (and the refused ``--signing-key``) for the simulator and the vehicle."""
    parser.add_argument(
        "--signing-key-file",
        metavar="FILE",
        help=f"MAVLink 2 signing: a file (mode 0600) whose first line is the key, 64 hex digits, or "
        f"a one-word passphrase hashed with SHA-256 as MAVProxy's `signing key WORD` does; "
        f"or set ${SIGNING_KEY_ENV}. Unsigned or wrongly signed packets are then refused",
    )
    parser.add_argument(
        "--signing-key",
        metavar="KEY",
        help=f"refused: a key on the command line is readable by every local user "
        f"(/proc/PID/cmdline); use --signing-key-file or ${SIGNING_KEY_ENV}",
    )


def signing_key_from_args(args, environ=None) -> str | None:
    """The signing key text from ``--signing-key-file`` or ``$COROBOT_MAVLINK_SIGNING_KEY`` (None: unsigned).

    ConfigError (``signing_key``) for a key given on the command line, both sources at once, or a file that
    is missing, too large, not text or readable by other users."""
    import os
    import stat

    from corobot.shared.errors import ConfigError

    environ = os.environ if environ is None else environ
    if getattr(args, "signing_key", None) is not None:
        raise ConfigError(
            "signing_key",
            f"a key on the command line is readable by every local user "
            f"(/proc/PID/cmdline): put it in a file (mode 0600) for "
            f"--signing-key-file, or in ${SIGNING_KEY_ENV}",
        )
    path = getattr(args, "signing_key_file", None)
    env = environ.get(SIGNING_KEY_ENV)
    if path is not None and env:
        raise ConfigError("signing_key", f"give the key once: --signing-key-file or ${SIGNING_KEY_ENV}, not both")
    if path is None:
        return env.strip() if env and env.strip() else None
    from corobot.shared.keyfile import read_small_text

    try:
        st = os.stat(path)
        text = read_small_text(path, "signing_key", what="signing key file")
    except FileNotFoundError:
        raise ConfigError("signing_key", f"signing key file {path} not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError("signing_key", f"cannot read signing key file {path}: {exc}") from None
    if stat.S_ISREG(st.st_mode) and st.st_mode & 0o077:
        raise ConfigError(
            "signing_key",
            f"signing key file {path} is accessible by other users (mode "
            f"{stat.S_IMODE(st.st_mode):04o}); run 'chmod 600 {path}'",
        )
    lines = text.strip().splitlines()
    if not lines or not lines[0].strip():
        raise ConfigError("signing_key", f"signing key file {path} is empty")
    return lines[0].strip()


# -- the mission flags every command shares: one definition, one validator each ---------------------------

#: Largest --time-scale: beyond it mission seconds outrun what any process can compute per wall second.
MAX_TIME_SCALE = 10000.0


def time_scale(text: str) -> float:
    """argparse type of ``--time-scale``: a finite number in (0, MAX_TIME_SCALE]."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not 0 < value <= MAX_TIME_SCALE:  # also refuses nan and inf
        raise argparse.ArgumentTypeError(f"must be a finite number in (0, {MAX_TIME_SCALE:g}], got {text!r}")
    return value


def mission_id(text: str) -> str:
    """argparse type of ``--mission``: a valid mission id (it is a chunk of every Zenoh key)."""
    from corobot.shared.messages import check_mission_id

    try:
        return check_mission_id(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_time_scale_argument(
    parser,
    *,
    default: float | None = None,
    shown_default: str = "1",
    what: str = "mission seconds per wall second; give every process the same K",
) -> None:
    """``--time-scale K``, the same flag and validator in every command (``default`` None: the config's)."""
    parser.add_argument(
        "--time-scale", type=time_scale, default=default, metavar="K", help=f"{what} (default {shown_default})"
    )


def add_mission_argument(
    parser, *, default: str | None = None, shown_default: str = "demo", what: str = "mission id scoping every Zenoh key"
) -> None:
    """``--mission ID``, the same flag and validator in every command (``default`` None: the config's)."""
    parser.add_argument(
        "--mission",
        type=mission_id,
        default=default,
        metavar="ID",
        help=f"{what}: 1-32 letters, digits, '_', '.', '-' (default {shown_default})",
    )
