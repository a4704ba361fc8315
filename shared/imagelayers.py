"""Layered thumbnails: a base image and refinements that build on it (both sides decode them alike).

Theory of operation
-------------------
What the operator sees of an image is ``compose(base, layers)``:

* ``base`` is the thumbnail a :class:`~shared.messages.LabelRequest` carries
  (a JPEG or a WebP, any size the vehicle chose to fit its byte budget);
* each *refinement layer* is a small image ``E`` (JPEG or WebP, usually larger
  than the picture so far) holding a residual: the picture so far is resized
  to ``E``'s size (bicubic) and ``E - 128`` is added, pixel by pixel, clipped to
  0..255. A grey (single-channel) layer corrects all three channels alike.

So a refinement carries only what the operator does not have yet -- the
detail lost to the base's size and quantisation -- never a new copy. The
vehicle runs the same :func:`compose` on the bytes it sent, so it knows the
operator's picture exactly and codes the next layer against it.

Both sides must decode alike: the same Pillow (libjpeg/libwebp) build gives
the same pixels. A different build changes a decoded pixel by a level or two,
which a later layer then corrects (the error does not grow layer by layer:
each layer is coded against the vehicle's own reconstruction, and the two
reconstructions differ only by the decoders' rounding).

Invariants: :func:`decode_image` and :func:`compose` raise only
:class:`ValueError` (text beginning ``"not a thumbnail"`` or ``"bad
refinement"``) for bytes they cannot use, never a Pillow exception, and
refuse images over :data:`MAX_DECODED_PIXELS` before decoding them.
"""

from __future__ import annotations

import io
from collections.abc import Sequence

import numpy as np
from PIL import Image, UnidentifiedImageError

MAX_DECODED_PIXELS = 1024 * 1024  # a thumbnail or layer is a few hundred pixels a side; refuse bombs
MAX_LAYERS = 4  # refinements an image may have (each <= a few kB): more is a new image, not a thumbnail

__all__ = ["MAX_DECODED_PIXELS", "MAX_LAYERS", "compose", "decode_image", "image_format", "is_thumbnail_bytes"]


def image_format(data: bytes) -> str | None:
    """``"jpeg"``, ``"webp"`` or None, from the bytes' magic numbers."""
    if data[:2] == b"\xff\xd8":
        return "jpeg"
    if len(data) >= 12 and data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "webp"
    return None


def is_thumbnail_bytes(data: bytes) -> bool:
    return image_format(bytes(data)) is not None


def decode_image(data: bytes, *, grey: bool = False) -> np.ndarray:
    """JPEG/WebP bytes -> ``(h, w, 3)`` uint8 RGB, or ``(h, w)`` uint8 with ``grey=True``."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ValueError(f"not a thumbnail: expected bytes, got {type(data).__name__}")
    data = bytes(data)
    fmt = image_format(data)
    if fmt is None:
        raise ValueError(f"not a thumbnail: neither JPEG nor WebP ({len(data)} bytes, begins {data[:4].hex()})")
    try:
        with Image.open(io.BytesIO(data), formats=["JPEG" if fmt == "jpeg" else "WEBP"]) as img:
            if img.width * img.height > MAX_DECODED_PIXELS:
                raise ValueError(f"not a thumbnail: {img.width}x{img.height} px is far too large")
            img.load()
            return np.asarray(img.convert("L" if grey else "RGB"), dtype=np.uint8).copy()
    except ValueError as exc:
        if str(exc).startswith("not a thumbnail"):
            raise
        raise ValueError(f"not a thumbnail: {exc}") from None
    except (UnidentifiedImageError, OSError, SyntaxError, EOFError, Image.DecompressionBombError) as exc:
        raise ValueError(f"not a thumbnail: {exc}") from None


def resize(rgb: np.ndarray, height_px: int, width_px: int) -> np.ndarray:
    """``rgb`` resized to ``(height_px, width_px, 3)`` float32 (bicubic, Pillow: identical on both sides)."""
    if rgb.shape[:2] == (height_px, width_px):
        return rgb.astype(np.float32)
    chans = [
        np.asarray(
            Image.fromarray(rgb[..., c].astype(np.float32), "F").resize((width_px, height_px), Image.Resampling.BICUBIC)
        )
        for c in range(3)
    ]
    return np.stack(chans, axis=-1)


def apply_layer(picture: np.ndarray, layer: bytes) -> np.ndarray:
    """The picture (uint8 RGB) after one refinement layer (see the module docstring)."""
    try:
        grey = Image.open(io.BytesIO(bytes(layer))).mode == "L"
    except Exception:  # noqa: BLE001 - decode_image below says what is wrong
        grey = False
    try:
        residual = decode_image(layer, grey=grey).astype(np.float32) - 128.0
    except ValueError as exc:
        raise ValueError(f"bad refinement: {exc}") from None
    if residual.ndim == 2:
        residual = residual[..., None]
    h, w = residual.shape[:2]
    if h < picture.shape[0] or w < picture.shape[1]:
        raise ValueError(
            f"bad refinement: a {w}x{h} px layer is smaller than the {picture.shape[1]}x"
            f"{picture.shape[0]} px picture it refines"
        )
    return np.clip(np.rint(resize(picture, h, w) + residual), 0, 255).astype(np.uint8)


def compose(base: bytes, layers: Sequence[bytes] = ()) -> np.ndarray:
    """``(h, w, 3)`` uint8: the base thumbnail with each refinement layer applied in order."""
    if len(layers) > MAX_LAYERS:
        raise ValueError(f"bad refinement: {len(layers)} layers, at most {MAX_LAYERS}")
    picture = decode_image(base)
    for layer in layers:
        picture = apply_layer(picture, layer)
    return picture
