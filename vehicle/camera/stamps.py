"""When a still was taken: EXIF, XMP, the file name, or the file's mtime (pure parsing).

Theory of operation
-------------------
A stills camera writes each picture to a folder; :func:`still_time` says when it was
taken, in POSIX seconds of the *camera's* clock, and from where, trying in order:

1. EXIF ``DateTimeOriginal`` (0x9003) + ``SubSecTimeOriginal`` (0x9291) +
   ``OffsetTimeOriginal`` (0x9011, e.g. ``+02:00``), in the Exif IFD;
   ``DateTime`` (0x0132) of IFD0 if there is no DateTimeOriginal;
2. XMP ``exif:DateTimeOriginal``, ``xmp:CreateDate`` or ``photoshop:DateCreated``
   (ISO 8601, e.g. ``2026-12-20T14:26:30.250+00:00``), as attribute or element;
3. the file name: the first ``YYYYMMDD`` ``[_-T]`` ``HHMMSS`` with an optional
   fraction after ``.``, ``_`` or ``-`` (``IMG_20261220_142630_250.jpg``,
   ``20261220T142630.25.png``; the fraction's digits are a decimal fraction:
   ``_250`` is 0.250 s);
4. the file's mtime (when it was written, which trails the exposure by the
   camera's processing and copy time: say so with the node's ``--latency-s``).

A time without a zone (EXIF without OffsetTimeOriginal, a file name) is read as
UTC; a camera set to local time is corrected with the node's clock offset (camera
clock minus true time, seconds: a camera on UTC+2 is ``--clock-offset-s 7200``).
A value that does not parse is skipped (the next way is tried) and named in the
result's ``problems`` so the node can log it.

:func:`exposure_meta` takes ExposureTime, FNumber and ISO from EXIF, so they stay in
the record with the image.
"""

from __future__ import annotations

import datetime as dt
import math
import re
from dataclasses import dataclass, field
from typing import Any, Mapping

__all__ = [
    "StillTime",
    "still_time",
    "exposure_meta",
    "parse_exif_datetime",
    "parse_name_time",
    "parse_xmp_time",
    "TIME_SOURCES",
]

TIME_SOURCES = ("exif", "xmp", "name", "mtime")

# EXIF tags (CIPA DC-008)
DATETIME = 0x0132
EXIF_IFD = 0x8769
DATETIME_ORIGINAL = 0x9003
OFFSET_TIME_ORIGINAL = 0x9011
SUBSEC_TIME_ORIGINAL = 0x9291
EXPOSURE_TIME = 0x829A
F_NUMBER = 0x829D
ISO = 0x8827

_NAME_RE = re.compile(r"(?<!\d)(\d{4})(\d{2})(\d{2})[_\-T]?(\d{2})(\d{2})(\d{2})(?:[._\-](\d{1,9}))?(?!\d)")
_XMP_RE = re.compile(
    rb"(?:exif:DateTimeOriginal|xmp:CreateDate|photoshop:DateCreated)\s*(?:=\s*[\"']([^\"']+)[\"']|>\s*([^<\s]+)\s*<)"
)
_OFFSET_RE = re.compile(r"^([+-])(\d{2}):?(\d{2})$")


@dataclass(frozen=True, slots=True)
class StillTime:
    posix_s: float | None  # camera clock; None: no time found at all
    source: str  # one of TIME_SOURCES, or "none"
    problems: tuple[str, ...] = field(default=())


def _finite(v: float) -> float | None:
    return v if math.isfinite(v) else None


def parse_exif_datetime(text: Any, subsec: Any = None, offset: Any = None) -> float:
    """``"YYYY:MM:DD HH:MM:SS"`` (+ sub-second digits, + ``"+HH:MM"``) -> POSIX seconds. ValueError if not."""
    if isinstance(text, bytes):
        text = text.decode("ascii", "replace")
    text = str(text).strip().rstrip("\x00")
    t = dt.datetime.strptime(text, "%Y:%m:%d %H:%M:%S")
    tz = dt.timezone.utc
    if offset:
        off = str(offset).strip().rstrip("\x00")
        m = _OFFSET_RE.match(off)
        if not m:
            raise ValueError(f"OffsetTimeOriginal {off!r} is not +HH:MM")
        sign = 1 if m.group(1) == "+" else -1
        tz = dt.timezone(sign * dt.timedelta(hours=int(m.group(2)), minutes=int(m.group(3))))
    s = t.replace(tzinfo=tz).timestamp()
    if subsec not in (None, ""):
        digits = str(subsec).strip().rstrip("\x00").strip()
        if not digits.isdigit():
            raise ValueError(f"SubSecTimeOriginal {digits!r} is not digits")
        s += int(digits) / 10 ** len(digits)
    return s


def parse_xmp_time(xmp: bytes | str | None) -> float | None:
    """The first DateTimeOriginal / CreateDate / DateCreated in an XMP packet, POSIX seconds; None if none."""
    if not xmp:
        return None
    raw = xmp.encode("utf-8", "replace") if isinstance(xmp, str) else bytes(xmp)
    m = _XMP_RE.search(raw)
    if not m:
        return None
    text = (m.group(1) or m.group(2)).decode("ascii", "replace").strip()
    if text.endswith("Z"):
        text = text[:-1] + "+00:00"
    t = dt.datetime.fromisoformat(text)  # ValueError if not ISO 8601
    if t.tzinfo is None:
        t = t.replace(tzinfo=dt.timezone.utc)
    return t.timestamp()


def parse_name_time(name: str) -> float | None:
    """The documented file-name pattern (module doc) -> POSIX seconds (UTC), or None if absent."""
    m = _NAME_RE.search(name)
    if not m:
        return None
    y, mo, d, h, mi, s, frac = m.groups()
    try:
        t = dt.datetime(int(y), int(mo), int(d), int(h), int(mi), int(s), tzinfo=dt.timezone.utc)
    except ValueError:
        return None
    return t.timestamp() + (int(frac) / 10 ** len(frac) if frac else 0.0)


def still_time(
    *,
    exif: Mapping[int, Any] | None,
    exif_ifd: Mapping[int, Any] | None,
    xmp: bytes | None,
    name: str,
    mtime_s: float | None,
    allowed: tuple[str, ...] = TIME_SOURCES,
) -> StillTime:
    """When the still was taken (camera clock), trying the ``allowed`` ways in the module doc's order."""
    problems: list[str] = []
    if "exif" in allowed and (exif or exif_ifd):
        ifd = exif_ifd or {}
        original = ifd.get(DATETIME_ORIGINAL)
        try:
            if original:
                return StillTime(
                    parse_exif_datetime(original, ifd.get(SUBSEC_TIME_ORIGINAL), ifd.get(OFFSET_TIME_ORIGINAL)), "exif"
                )
            if exif and exif.get(DATETIME):
                return StillTime(parse_exif_datetime(exif[DATETIME]), "exif")
        except ValueError as exc:
            problems.append(f"EXIF time unreadable ({exc})")
    if "xmp" in allowed and xmp:
        try:
            t = parse_xmp_time(xmp)
            if t is not None:
                return StillTime(t, "xmp", tuple(problems))
        except ValueError as exc:
            problems.append(f"XMP time unreadable ({exc})")
    if "name" in allowed:
        t = parse_name_time(name)
        if t is not None:
            return StillTime(t, "name", tuple(problems))
    if "mtime" in allowed and mtime_s is not None and math.isfinite(mtime_s):
        return StillTime(float(mtime_s), "mtime", tuple(problems))
    return StillTime(None, "none", tuple(problems))


def _number(v: Any) -> float | None:
    try:
        if isinstance(v, tuple) and len(v) == 2:
            return _finite(float(v[0]) / float(v[1])) if v[1] else None
        return _finite(float(v))
    except (TypeError, ValueError, ZeroDivisionError):
        return None


def exposure_meta(exif_ifd: Mapping[int, Any] | None) -> dict:
    """``exposure_s``, ``f_number``, ``iso`` from the Exif IFD, those present."""
    out: dict = {}
    if not exif_ifd:
        return out
    for key, tag in (("exposure_s", EXPOSURE_TIME), ("f_number", F_NUMBER), ("iso", ISO)):
        v = exif_ifd.get(tag)
        if isinstance(v, (list, tuple)) and v and not (len(v) == 2 and key != "iso"):
            v = v[0]
        n = _number(v)
        if n is not None:
            out[key] = round(n, 6) if key != "iso" else int(n)
    return out
