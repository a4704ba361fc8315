"""Thumbnails sized for the link, and refinements of them on request.

Theory of operation
-------------------
The full image stays onboard; the operator gets the best image that fits a
byte budget, and on request further layers that refine it
(:mod:`shared.imagelayers` says how a layer applies).

**What the vehicle sends** (:func:`fit_best_thumbnail`, chosen by measurement,
see docs/results.md "Thumbnails the operator can judge"): every candidate
format (WebP, JPEG), colour or grey, and side (the image halved while the
short side >= ``min_side_px``) is encoded at the highest quality that fits the
budget; the candidate whose picture, scaled back to the image's size, is
closest to the image (RMS error over the RGB pixels) wins. At 300 B a colour
WebP won every image measured (docs/results.md): a flat 8 x 8 colour image
takes 48 bytes as WebP and 197 as a trimmed JPEG (headers, tables), so WebP
affords a picture at a far higher quality. AVIF (Pillow writes it) is no candidate: a flat 8 x 8
AVIF alone takes ~300 bytes (ftyp, meta, iloc, ...).

**Refinements** (:func:`fit_refinement`): the residual between the image (at
a side >= the picture's) and what the operator has, coded the same way (format,
colour/grey, side, quality searched; least RMS error wins) within the layer's
byte budget. The vehicle composes the layers it sent exactly as the station
does, so each layer corrects what the station really shows.

**The legacy JPEG thumbnail** (:func:`fit_thumbnail`, :func:`encode_thumbnail`;
kept unchanged for the in-process study, whose link timing depends on it, and
as "today's thumbnail" the benchmark compares with) walks candidates from best
to worst and returns the first that fits:

    colour, full size,  quality 95, 90, ..., 10, 5, 1
    colour, half size,  ...   (halving while the short side >= min_side_px)
    grayscale, full size, ... (last resort, see below)

so the choice is the lexicographic maximum of (colour, side, quality) over
all candidates that fit. Because the set of fitting candidates only grows
with the budget, a bigger budget never gives a worse-ranked thumbnail.

Header overhead dominates at these sizes (a default Pillow colour JPEG is
~280 bytes before any pixel data), so every candidate is a standard baseline
JPEG with the fat trimmed:

* one quantisation table shared by luma and chroma (saves 69 bytes; the
  table is libjpeg's own luma table at that quality, read back from Pillow);
* ``optimize=True``: Huffman tables built for this image only (often halves
  the DHT segments);
* no APPn/COM segments: no JFIF header (18 bytes) and no EXIF/metadata. A
  3-component JPEG without JFIF is decoded as YCbCr by libjpeg, browsers and
  Pillow alike, so the bytes can still be written straight to a ``.jpg``.

Grayscale is the last resort because colour is the strongest cue to what a
seabed tile shows, but a 32x32 grey tile (~160 bytes) still shows texture
where no colour JPEG fits (about 200 bytes is the floor for colour).

Invariants: output always decodes with :func:`decode_thumbnail` (and any
JPEG reader) to ``(h, w, 3)`` uint8; it never exceeds ``max_bytes``.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from PIL import Image, UnidentifiedImageError

QUALITIES = (95, 90, 85, 80, 75, 70, 65, 60, 55, 50, 45, 40, 35, 30, 25, 20, 15, 10, 5, 1)
MAX_DECODED_PIXELS = 4096 * 4096  # refuse decompression bombs from the link

__all__ = [
    "Thumbnail",
    "Layer",
    "decode_thumbnail",
    "encode_thumbnail",
    "fit_thumbnail",
    "fit_best_thumbnail",
    "fit_refinement",
    "FORMATS",
]

#: Candidate formats of the best thumbnail and of refinement layers (see the module docstring).
FORMATS = ("webp", "jpeg")
_WEBP_QUALITY = (1, 100)
_GOOD_ENOUGH_QUALITY = 90  # a side that fits at this quality or better: smaller sides are not tried


@dataclass(frozen=True)
class Thumbnail:
    """An encoded thumbnail and how it was made (for logs and tests)."""

    data: bytes
    quality: int  # libjpeg quality 1..95
    width_px: int
    height_px: int
    grayscale: bool
    format: str = "jpeg"
    rms_error: float | None = None  # of the picture scaled back to the image's size (0..255), when measured


@lru_cache(maxsize=None)
def _quant_table(quality: int) -> tuple[int, ...]:
    """libjpeg's luma table at ``quality``, in the order Pillow's ``qtables`` expects."""
    buf = io.BytesIO()
    Image.new("L", (8, 8)).save(buf, "JPEG", quality=quality)
    from PIL.JpegImagePlugin import JpegImageFile  # loaded by the save above

    jpeg = Image.open(io.BytesIO(buf.getvalue()))
    assert isinstance(jpeg, JpegImageFile), "it was just saved as a JPEG"
    return tuple(jpeg.quantization[0])


def _strip_app_segments(jpeg: bytes) -> bytes:
    """Drop APP0..APP15 and COM segments (JFIF, EXIF, comments) before the scan."""
    out, i = [jpeg[:2]], 2
    while i + 4 <= len(jpeg) and jpeg[i] == 0xFF:
        marker = jpeg[i + 1]
        length = int.from_bytes(jpeg[i + 2 : i + 4], "big")
        if marker == 0xDA:  # start of scan: the rest is entropy-coded data
            break
        if not (0xE0 <= marker <= 0xEF or marker == 0xFE):
            out.append(jpeg[i : i + 2 + length])
        i += 2 + length
    out.append(jpeg[i:])
    return b"".join(out)


def _encode(img: Image.Image, quality: int) -> bytes:
    buf = io.BytesIO()
    img.save(buf, "JPEG", qtables=[list(_quant_table(quality))], optimize=True)
    return _strip_app_segments(buf.getvalue())


def _sides(h: int, w: int, min_side_px: int) -> list[tuple[int, int]]:
    sizes = [(h, w)]
    while True:
        nh, nw = max(1, round(sizes[-1][0] / 2)), max(1, round(sizes[-1][1] / 2))
        if min(nh, nw) < min_side_px or (nh, nw) == sizes[-1]:
            return sizes
        sizes.append((nh, nw))


def fit_thumbnail(rgb: np.ndarray, *, max_bytes: int, min_side_px: int = 8) -> Thumbnail:
    """Best JPEG of ``rgb`` ((h, w, 3) uint8) within ``max_bytes``; see module docstring.

    Raises ``ValueError`` on a bad image/arguments, or when even the smallest
    candidate (grayscale, smallest side, quality 1) is larger than ``max_bytes``.
    """
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8 or min(rgb.shape[:2]) < 1:
        raise ValueError(f"thumbnail input must be an (h, w, 3) uint8 image, got {rgb.dtype} {rgb.shape}")
    if int(max_bytes) != max_bytes or max_bytes < 1:
        raise ValueError(f"max_bytes must be a positive integer, got {max_bytes!r}")
    if int(min_side_px) != min_side_px or min_side_px < 1:
        raise ValueError(f"min_side_px must be a positive integer, got {min_side_px!r}")
    full = Image.fromarray(rgb, "RGB")
    smallest = None
    for grayscale in (False, True):
        for h, w in _sides(rgb.shape[0], rgb.shape[1], int(min_side_px)):
            img = full if (h, w) == rgb.shape[:2] else full.resize((w, h), Image.Resampling.LANCZOS)
            if grayscale:
                img = img.convert("L")
            for q in QUALITIES:
                data = _encode(img, q)
                if len(data) <= max_bytes:
                    return Thumbnail(data, q, w, h, grayscale)
            smallest = (len(data), w, h, grayscale) if smallest is None or len(data) < smallest[0] else smallest
    assert smallest is not None, "there is always a side (the image's own) and a quality to try"
    n, w, h, grey = smallest
    raise ValueError(
        f"cannot fit a JPEG thumbnail in {max_bytes} bytes: the smallest candidate "
        f"({w}x{h} px, {'grayscale' if grey else 'colour'}, quality 1) takes {n} bytes; "
        f"raise max_bytes or lower min_side_px (now {min_side_px})"
    )


@lru_cache(maxsize=None)
def smallest_thumbnail_bytes(min_side_px: int = 8) -> int:
    """A budget every image fits: the size of the last candidate :func:`fit_thumbnail` tries (grayscale,
    ``min_side_px`` square, quality 1) for a worst-case image (seeded noise), measured once. A
    ``thumbnail_bytes`` below it would fail at the first label request, so configs are checked against it."""
    rng = np.random.default_rng(0)
    noise = Image.fromarray(rng.integers(0, 256, (min_side_px, min_side_px), dtype=np.uint8), "L")
    return len(_encode(noise, 1))


def encode_thumbnail(rgb: np.ndarray, *, max_bytes: int, min_side_px: int = 8) -> bytes:
    """JPEG bytes of ``rgb`` ((h, w, 3) uint8), at most ``max_bytes`` long; see :func:`fit_thumbnail`."""
    return fit_thumbnail(rgb, max_bytes=max_bytes, min_side_px=min_side_px).data


def decode_thumbnail(data: bytes) -> np.ndarray:
    """JPEG bytes -> (h, w, 3) uint8 RGB. ``ValueError("not a JPEG thumbnail: ...")`` otherwise."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ValueError(f"not a JPEG thumbnail: expected bytes, got {type(data).__name__}")
    data = bytes(data)
    if not data.startswith(b"\xff\xd8"):
        raise ValueError(f"not a JPEG thumbnail: no JPEG start marker ({len(data)} bytes, begins {data[:4].hex()})")
    try:
        with Image.open(io.BytesIO(data)) as img:
            if img.format != "JPEG":
                raise ValueError(f"not a JPEG thumbnail: Pillow reads it as {img.format}")
            if img.width * img.height > MAX_DECODED_PIXELS:
                raise ValueError(f"not a JPEG thumbnail: {img.width}x{img.height} px is far too large")
            img.load()
            return np.asarray(img.convert("RGB"), dtype=np.uint8).copy()
    except ValueError as exc:
        if str(exc).startswith("not a JPEG thumbnail"):
            raise
        raise ValueError(f"not a JPEG thumbnail: {exc}") from None
    except (UnidentifiedImageError, OSError, SyntaxError, Image.DecompressionBombError) as exc:
        raise ValueError(f"not a JPEG thumbnail: {exc}") from None


# --------------------------------------------------------------------------
# The best thumbnail and its refinements (chosen by measured error)
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class Layer:
    """One refinement layer: its bytes and the picture's size once it is applied."""

    data: bytes
    width_px: int
    height_px: int
    format: str
    grayscale: bool
    quality: int
    rms_error: float  # of the refined picture scaled back to the image's size


def _encode_any(img: Image.Image, fmt: str, quality: int) -> bytes:
    if fmt == "jpeg":
        return _encode(img, max(1, min(95, quality)))
    buf = io.BytesIO()
    img.save(buf, "WEBP", quality=quality, method=6)  # method 6: the slowest, smallest (ms at these sizes)
    return buf.getvalue()


def _highest_fitting(img: Image.Image, fmt: str, max_bytes: int) -> tuple[int, bytes] | None:
    """(quality, bytes) of the highest quality whose encoding fits, by bisection (size grows with quality)."""
    lo, hi = _WEBP_QUALITY if fmt == "webp" else (1, 95)
    data = _encode_any(img, fmt, lo)
    if len(data) > max_bytes:
        return None
    best = (lo, data)
    while lo < hi:
        mid = (lo + hi + 1) // 2
        data = _encode_any(img, fmt, mid)
        if len(data) <= max_bytes:
            best, lo = (mid, data), mid
        else:
            hi = mid - 1
    return best


def _rms(picture: np.ndarray, rgb: np.ndarray) -> float:
    from corobot.shared.imagelayers import resize

    up = resize(picture, rgb.shape[0], rgb.shape[1])
    return float(np.sqrt(np.mean((np.clip(up, 0, 255) - rgb.astype(np.float32)) ** 2)))


def _check(rgb: np.ndarray, max_bytes: int) -> np.ndarray:
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8 or min(rgb.shape[:2]) < 1:
        raise ValueError(f"thumbnail input must be an (h, w, 3) uint8 image, got {rgb.dtype} {rgb.shape}")
    if int(max_bytes) != max_bytes or max_bytes < 1:
        raise ValueError(f"max_bytes must be a positive integer, got {max_bytes!r}")
    return rgb


def fit_best_thumbnail(
    rgb: np.ndarray, *, max_bytes: int, min_side_px: int = 8, formats: tuple[str, ...] = FORMATS
) -> Thumbnail:
    """The thumbnail of ``rgb`` within ``max_bytes`` whose picture is closest to it; see the module docstring.

    Falls back to :func:`fit_thumbnail` (the legacy JPEG walk, with its error) when no candidate fits.
    """
    from corobot.shared.imagelayers import decode_image

    rgb = _check(rgb, max_bytes)
    full = Image.fromarray(rgb, "RGB")
    best: Thumbnail | None = None
    best_err = float("inf")  # best's rms_error
    for grayscale in (False, True):  # grey only when no colour candidate fits: colour is the strongest cue
        for h, w in _sides(rgb.shape[0], rgb.shape[1], int(min_side_px)):
            img = full if (h, w) == rgb.shape[:2] else full.resize((w, h), Image.Resampling.LANCZOS)
            src = img.convert("L") if grayscale else img
            top = 0
            for fmt in formats:
                found = _highest_fitting(src, fmt, int(max_bytes))
                if found is None:
                    continue
                q, data = found
                top = max(top, q)
                err = _rms(decode_image(data), rgb)
                if best is None or err < best_err:
                    best, best_err = Thumbnail(data, q, w, h, grayscale, fmt, err), err
            if top >= _GOOD_ENOUGH_QUALITY:  # fits nearly losslessly: a smaller side can only lose detail
                break
        if best is not None:
            break
    if best is None:
        return fit_thumbnail(rgb, max_bytes=max_bytes, min_side_px=min_side_px)
    return best


def fit_refinement(
    rgb: np.ndarray, sent: list[bytes] | tuple[bytes, ...], *, max_bytes: int, formats: tuple[str, ...] = FORMATS
) -> Layer:
    """The next refinement layer of ``rgb`` given the layers ``sent`` (thumbnail first), within ``max_bytes``.

    Candidates: the image at each side from the picture's (rounded up to a halving of the image) to the
    image's own, colour or grey residual, each format at its highest fitting quality; the one leaving the
    least RMS error wins. ValueError if ``sent`` does not decode or no candidate fits.
    """
    from corobot.shared.imagelayers import apply_layer, compose, resize

    rgb = _check(rgb, max_bytes)
    picture = compose(sent[0], list(sent[1:]))
    full = Image.fromarray(rgb, "RGB")
    best: Layer | None = None
    for grayscale in (False, True):  # a grey residual only when no colour one fits
        for h, w in _sides(rgb.shape[0], rgb.shape[1], 1):
            if h < picture.shape[0] or w < picture.shape[1]:
                break
            target = np.asarray(
                full if (h, w) == rgb.shape[:2] else full.resize((w, h), Image.Resampling.LANCZOS), dtype=np.float32
            )
            residual = target - resize(picture, h, w)
            r = residual.mean(axis=2) if grayscale else residual
            img = Image.fromarray(np.clip(np.rint(r + 128.0), 0, 255).astype(np.uint8), "L" if grayscale else "RGB")
            top = 0
            for fmt in formats:
                found = _highest_fitting(img, fmt, int(max_bytes))
                if found is None:
                    continue
                q, data = found
                top = max(top, q)
                err = _rms(apply_layer(picture, data), rgb)
                if best is None or err < best.rms_error:
                    best = Layer(data, w, h, fmt, grayscale, q, err)
            if top >= _GOOD_ENOUGH_QUALITY:
                break
        if best is not None:
            break
    if best is None:
        raise ValueError(f"no refinement of a {rgb.shape[1]}x{rgb.shape[0]} px image fits in {max_bytes} bytes")
    return best
