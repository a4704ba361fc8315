"""What the simulated camera is: textures, water, lights, sensor -- one frozen config.

Theory of operation
-------------------
:class:`CameraConfig` holds every user-facing camera setting, with units in
the names; :class:`sim.world.camera.Camera` reads it, world files store it as
JSON (``camera_json``), ``corobot sim``/``rehearse`` pick a preset by name and
override a few fields. ``CameraConfig()`` is today's procedural camera, pixel
for pixel; ``PRESETS["underwater"]`` is the realistic default of a rehearsal
(photographic textures, Jerlov coastal type 1C water, 3 m altitude, lights on
the vehicle, sensor noise, JPEG).

Invariants
----------
* ``validate()`` raises :class:`~shared.errors.ConfigError` naming the field,
  with a message a person can act on; a config that validates renders.
  (Whether a photo texture is big enough for a tile depends on ``tile_px`` too,
  so :class:`Camera` checks that when it is built, naming ``altitude_m`` or
  ``tile_px``.)
* ``from_dict(dataclasses.asdict(c)) == c`` and ``from_json(c.to_json()) == c``;
  unknown keys are a ConfigError naming them.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from typing import Any

from corobot.shared.errors import ConfigError
from corobot.sim.world.underwater import WATER_TYPES

TEXTURES = ("procedural", "photo")
LIGHTS = ("uniform", "vehicle")
VIGNETTING = ("none", "cos4", "gaussian")

__all__ = [
    "CameraConfig",
    "LIGHTS",
    "PRESETS",
    "TEXTURES",
    "VIGNETTING",
    "add_camera_arguments",
    "camera_config",
    "preset",
]


@dataclass(frozen=True, slots=True, kw_only=True)
class CameraConfig:
    """Settings of the simulated downward camera (see docs/camera.md for the model and sources)."""

    textures: str = "procedural"  # "procedural" (saturated synthetic patterns) | "photo" (tinted photographs)
    texture_scale: float = 1.0  # > 1 draws the seabed's grain larger (coarser sediment), < 1 finer
    water: str = "none"  # "none" or a Jerlov type: I, IA, IB, II, III (ocean), 1C, 3C, 5C, 7C, 9C (coastal)
    altitude_m: float = 3.0  # height above the seabed when render() is not told one
    seabed_depth_m: float | None = None  # flat seabed for the sim's camera: altitude = this - vehicle depth
    fov_deg: float = 60.0  # full field of view across the tile (sets the light angles and blur length)
    lights: str = "uniform"  # "uniform": even unit light; "vehicle": lamps beside the camera (1/r^2)
    light_power: float = 1.0  # vehicle: white seabed at nadir, 1 m, clear water, in sensor full scales
    vignetting: str = "none"  # "none" | "cos4" (lens fall-off) | "gaussian" (a lamp's spot)
    spot_sigma_deg: float = 30.0  # "gaussian": angular spread of the spot
    light_offset_m: float = 0.5  # lamp-camera separation: backscatter starts this far out
    backscatter: float = 1.0  # multiplier on the water type's backscatter (0 turns the veil off)
    exposure_s: float = 0.0  # exposure time: speed * exposure_s of travel blurs the image
    noise: bool = False  # photon shot noise + read noise
    full_well_e: float = 5000.0  # electrons at full scale (shot noise is sqrt of the count)
    read_noise_e: float = 8.0  # read noise, electrons rms
    jpeg_quality: int | None = None  # None: raw pixels; 1..95: JPEG round trip (Pillow) at that quality

    def validate(self) -> None:
        _choice("textures", self.textures, TEXTURES)
        _choice("water", self.water, ("none", *WATER_TYPES))
        _choice("lights", self.lights, LIGHTS)
        _choice("vignetting", self.vignetting, VIGNETTING)
        _positive("texture_scale", self.texture_scale)
        _positive("altitude_m", self.altitude_m, what="the height above the seabed")
        if self.seabed_depth_m is not None:
            _positive("seabed_depth_m", self.seabed_depth_m)
        if not (_finite(self.fov_deg) and 5.0 <= self.fov_deg <= 120.0):
            raise ConfigError("fov_deg", f"must be in [5, 120] degrees, got {self.fov_deg!r}")
        _positive("spot_sigma_deg", self.spot_sigma_deg)
        for name in ("light_power", "light_offset_m", "backscatter", "exposure_s", "read_noise_e"):
            value = getattr(self, name)
            if not (_finite(value) and value >= 0):
                raise ConfigError(name, f"must be a finite number >= 0, got {value!r}")
        _positive("full_well_e", self.full_well_e)
        if not isinstance(self.noise, bool):
            raise ConfigError("noise", f"must be true or false, got {self.noise!r}")
        q = self.jpeg_quality
        if q is not None and (isinstance(q, bool) or not isinstance(q, int) or not 1 <= q <= 95):
            raise ConfigError(
                "jpeg_quality",
                f"must be a whole number in 1..95 (Pillow's useful range) or None for raw pixels, got {q!r}",
            )

    @property
    def plain_optics(self) -> bool:
        """True if image formation is the identity (clear water, even light, no noise, blur or JPEG)."""
        return (
            self.water == "none"
            and self.lights == "uniform"
            and self.light_power == 1.0
            and self.vignetting == "none"
            and self.exposure_s == 0.0
            and not self.noise
            and self.jpeg_quality is None
        )

    # -- (de)serialisation ------------------------------------------------------------------
    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> CameraConfig:
        """A dict (``dataclasses.asdict``, TOML table, JSON) -> validated config; unknown keys are an error."""
        if not isinstance(data, dict):
            raise ConfigError("camera", f"expected a table of camera settings, got {type(data).__name__}")
        known = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - set(known))
        if unknown:
            raise ConfigError(
                "camera." + unknown[0],
                f"unknown camera setting{'s' if len(unknown) > 1 else ''} "
                f"{', '.join(unknown)} (known: {', '.join(known)})",
            )
        kwargs = {}
        for name, value in data.items():
            annotation = known[name].type
            assert isinstance(annotation, str), "from __future__ import annotations: each field's type is its text"
            kwargs[name] = _typed(name, value, annotation)
        config = cls(**kwargs)
        config.validate()
        return config

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> CameraConfig:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ConfigError("camera", f"not valid JSON ({exc})") from None
        return cls.from_dict(data)

    @classmethod
    def underwater(cls, **changes: Any) -> CameraConfig:
        """The realistic photographic-underwater preset, with optional field changes."""
        return dataclasses.replace(PRESETS["underwater"], **changes)


def _typed(name: str, value: Any, annotation: str) -> Any:
    """Check one JSON/TOML value against its field's annotation (``from __future__`` makes it a string)."""
    if value is None and "None" in annotation:
        return None
    if annotation.startswith("bool"):
        ok = isinstance(value, bool)
    elif annotation.startswith("float"):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        value = float(value) if ok else value
    elif annotation.startswith("int"):
        ok = isinstance(value, int) and not isinstance(value, bool)
    else:
        ok = isinstance(value, str)
    if not ok:
        raise ConfigError(name, f"expected {annotation.replace(' | None', ' or null')}, got {value!r}")
    return value


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _positive(name: str, value: Any, what: str = "") -> None:
    if not (_finite(value) and value > 0):
        raise ConfigError(name, f"must be a finite number > 0{' (' + what + ')' if what else ''}, got {value!r}")


def _choice(name: str, value: Any, options: tuple[str, ...]) -> None:
    if value not in options:
        raise ConfigError(name, f"unknown {name} {value!r}; choose one of {', '.join(options)}")


#: Named cameras other code and the CLIs refer to. "underwater" is what a rehearsal sees by default.
PRESETS: dict[str, CameraConfig] = {
    "procedural": CameraConfig(),
    "photo": CameraConfig(textures="photo"),
    "underwater": CameraConfig(
        textures="photo",
        water="1C",
        altitude_m=3.0,
        lights="vehicle",
        light_power=16.0,
        vignetting="cos4",
        exposure_s=0.02,
        noise=True,
        jpeg_quality=85,
    ),
}


def preset(name: str) -> CameraConfig:
    """``PRESETS[name]``, or a ConfigError listing the names."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ConfigError("camera", f"unknown camera preset {name!r}; choose one of {', '.join(PRESETS)}") from None


# ------------------------------------------------------------------ command-line flags
def add_camera_arguments(group, default: str = "underwater") -> None:
    """``--camera``, ``--water``, ``--altitude-m`` (``corobot sim``, ``rehearse``, ``experiment``); all default
    to None, the caller applying ``default`` (named in the help)."""
    group.add_argument(
        "--camera",
        metavar="PRESET",
        choices=tuple(PRESETS),
        help="how the camera draws the seabed: " + ", ".join(PRESETS) + f" (default {default}). "
        "underwater: photos of gravel/grass/brick/moon tinted like sediment, "
        "seen through Jerlov 1C coastal water from 3 m under the vehicle's own lamps, with "
        "backscatter, vignetting, motion blur, sensor noise and JPEG; photo: the same "
        "textures evenly lit in clear water; procedural: the old saturated synthetic "
        "patterns (a colour histogram tells topics apart). Overrides a .npz world's camera",
    )
    group.add_argument(
        "--water",
        metavar="TYPE",
        type=_water,
        help="Jerlov water type setting the per-colour attenuation and backscatter: ocean I, IA, "
        "IB, II, III (clearest first), coastal 1C, 3C, 5C, 7C, 9C (most turbid last), or none; "
        "red is lost first except in turbid coastal water. Overrides the preset's",
    )
    group.add_argument(
        "--altitude-m",
        type=float,
        metavar="M",
        help="camera height above the seabed in metres (preset: 3). Higher shows more seabed at "
        "a finer grain, darker and more veiled; the sim has no bathymetry, so it is fixed "
        "for the whole mission",
    )


def _water(text: str) -> str:
    name = text.strip().upper()
    return "none" if name == "NONE" else name


def camera_config(
    base: CameraConfig, *, camera: str | None, water: str | None, altitude_m: float | None
) -> CameraConfig:
    """``base`` (or the named preset) with the flags' fields replaced; validated."""
    config = preset(camera) if camera is not None else base
    changes: dict[str, Any] = {k: v for k, v in (("water", water), ("altitude_m", altitude_m)) if v is not None}
    config = dataclasses.replace(config, **changes)
    config.validate()
    return config
