"""Mission key files: 32 random bytes as 64 hex digits and a newline, mode 0600.

``corobot keygen PATH`` (and ``corobot rehearse``, into the mission folder)
writes one; ``--key FILE`` gives it to ``corobot vehicle``, ``corobot topside``
and ``corobot command``. Copy the same file to every host of the mission, by a
channel you trust (scp, a USB stick), never over the topside network in clear.

A file others can read or write is refused (like ssh's private keys): anyone
who reads the key can steer the vehicle. Errors are
:class:`~shared.errors.ConfigError` naming the flag and the file.
"""

from __future__ import annotations

import os
import secrets
import stat
from pathlib import Path

from corobot.shared.auth import KEY_BYTES, key_id
from corobot.shared.errors import ConfigError

__all__ = ["generate_key", "write_key_file", "load_key_file", "parse_key_text", "ReplayMemory"]


def generate_key() -> bytes:
    """32 bytes from the OS's CSPRNG."""
    return secrets.token_bytes(KEY_BYTES)


def parse_key_text(text: str, field: str = "--key") -> bytes:
    """64 hex digits (surrounding whitespace ignored) -> 32 bytes; ConfigError naming ``field`` otherwise."""
    t = text.strip()
    if len(t) != 2 * KEY_BYTES:
        raise ConfigError(
            field,
            f"a mission key is {2 * KEY_BYTES} hex digits, got {len(t)} characters "
            f"(make one with 'corobot keygen FILE')",
        )
    try:
        return bytes.fromhex(t)
    except ValueError:
        raise ConfigError(field, "a mission key is 64 hex digits; this has other characters") from None


def write_key_file(path: str | os.PathLike, key: bytes | None = None, *, force: bool = False) -> bytes:
    """Write ``key`` (default: a new one) to ``path`` with mode 0600; returns the key.

    Refuses to replace an existing file unless ``force`` (ConfigError naming PATH).
    """
    key = generate_key() if key is None else key
    p = Path(path)
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if force else os.O_EXCL)
    try:
        fd = os.open(p, flags, 0o600)
    except FileExistsError:
        raise ConfigError(
            "PATH",
            f"{p} exists; not replacing a mission key (use --force to overwrite, and give "
            f"the new key to every process)",
        ) from None
    except OSError as exc:
        raise ConfigError("PATH", f"cannot write {p}: {exc.strerror}") from None
    try:
        os.fchmod(fd, 0o600)  # O_CREAT's mode does not apply to a file that already existed (--force)
        os.write(fd, (key.hex() + "\n").encode("ascii"))
        os.fsync(fd)
    finally:
        os.close(fd)
    return key


#: Longest key file read: a key is a line; a bigger "file" (/dev/zero, a wrong path) is refused, never read to the end.
MAX_KEY_FILE_BYTES = 4096


def read_small_text(path: str | os.PathLike, field: str, *, what: str, limit: int = MAX_KEY_FILE_BYTES) -> str:
    """The text of ``path``, read as ASCII up to ``limit`` bytes; ConfigError naming ``field`` if longer.

    Bounded so that ``--key /dev/zero`` or a large file is a one-line error at once, not a hang.
    OSError and UnicodeDecodeError pass to the caller."""
    with open(path, "rb") as f:
        data = f.read(limit + 1)
    if len(data) > limit:
        raise ConfigError(field, f"{what} {path} is not a key: it holds more than {limit} bytes")
    return data.decode("ascii")


def load_key_file(path: str | os.PathLike, field: str = "--key") -> bytes:
    """The key in ``path``; ConfigError naming ``field`` if missing, unreadable, malformed or readable by others."""
    p = Path(path)
    try:
        st = p.stat()
        text = read_small_text(p, field, what="mission key file")
    except FileNotFoundError:
        raise ConfigError(field, f"mission key file {p} not found (make one with 'corobot keygen {p}')") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(field, f"cannot read mission key file {p}: {exc}") from None
    if stat.S_ISREG(st.st_mode) and st.st_mode & 0o077:
        raise ConfigError(
            field,
            f"mission key file {p} is accessible by other users (mode "
            f"{stat.S_IMODE(st.st_mode):04o}); run 'chmod 600 {p}'",
        )
    try:
        return parse_key_text(text, field)
    except ConfigError as exc:
        raise ConfigError(field, f"{p}: {exc.problem}") from None


def describe(key: bytes) -> str:
    """'key id 1a2b3c4d' for logs (the id, never the key)."""
    return f"key id {key_id(key)}"


#: What every process logs when it runs without a key.
INSECURE_WARNING = (
    "INSECURE: running without a mission key (--insecure): messages are not authenticated, so "
    "anyone on the vehicle or topside network can label images, send label requests and "
    "command the vehicle (start, pause, abort)"
)


def mission_key(key_file: str | None, insecure: bool, field: str = "--key") -> bytes | None:
    """The mission key from ``key_file``; None only if ``insecure``. ConfigError naming ``field`` otherwise.

    Secure by default: neither a key nor ``insecure`` is an error, and so is both.
    """
    if key_file and insecure:
        raise ConfigError(field, "give either --key FILE or --insecure, not both")
    if key_file:
        return load_key_file(key_file, field)
    if insecure:
        return None
    raise ConfigError(
        field,
        "no mission key: give --key FILE (make one with 'corobot keygen FILE' and give the "
        "same file to the vehicle, topside and command), or --insecure to run without "
        "authentication",
    )


class ReplayMemory:
    """A receiver's replay guard that survives a restart: the newest counter per sender, in a file.

    Genuine messages recorded before a restart must stay refused after it, so every accepted
    message moves the file (written whole and renamed into place: a kill -9 leaves the old or
    the new file, never half of one; a few small writes a second at link rates). A missing or
    unreadable file starts an empty guard, with the reason in ``problem``.
    """

    def __init__(self, path: str | os.PathLike | None) -> None:
        from corobot.shared.auth import ReplayGuard

        self.path = Path(path) if path is not None else None
        self.problem = ""
        floors: dict[int, int] = {}
        if self.path is not None and self.path.exists():
            try:
                import json

                floors = {int(k): int(v) for k, v in json.loads(self.path.read_text()).items()}
            except (OSError, ValueError, TypeError, AttributeError) as exc:
                self.problem = f"{self.path}: unreadable replay memory ({exc}); starting an empty one"
                floors = {}
        self.guard = ReplayGuard(floors=floors)
        self._saved = dict(floors)

    def save(self) -> None:
        """Write the guard's newest counters if they moved (call after each accepted message)."""
        newest = self.guard.newest()
        if self.path is None or newest == self._saved:
            return
        import json

        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text(json.dumps({str(k): v for k, v in newest.items()}))
        os.replace(tmp, self.path)
        self._saved = newest
