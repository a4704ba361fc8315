"""Underwater image formation for the simulated camera (Jaffe-McGlamery style, single scattering).

Theory of operation
-------------------
The camera looks straight down from altitude ``a`` over a flat seabed whose
reflectance (albedo, linear RGB) is the texture mosaic. A pixel at angle
``theta`` off the optical axis sees the seabed at range ``R = a / cos(theta)``.
Per colour channel ``c`` the sensor signal (in full scales) is

    S_c = rho_c * E(theta) * exp(-2 k_c R) * V(theta)      direct: lamp -> seabed -> camera
        + B_c(R) * V(theta)                                 backscatter: the lit water in between

* lights ``"vehicle"``: lamps beside the camera; irradiance on the seabed
  ``E = P cos(theta) / R^2`` (inverse square and Lambert's cosine), ``P`` =
  ``light_power`` = what a white seabed at nadir, 1 m away, in clear water,
  gives. Lights ``"uniform"``: ``E = light_power`` everywhere (the legacy
  camera, or an idealised even light); water still attenuates it over 2R.
* ``exp(-2 k_c R)``: the light path is lamp -> seabed -> camera, about twice
  the altitude. ``k_c`` is the band-averaged diffuse attenuation K_d of the
  Jerlov water type (table below): red is lost first in ocean and coastal 1C
  water; in turbid coastal water (5C and up) yellow substance takes blue first.
  K_d rather than the beam attenuation ``c`` is the usual "effective"
  coefficient for imaging (forward-scattered light still reaches the sensor).
* backscatter (Jaffe 1990, IEEE J. Oceanic Eng. 15(2):101, single scattering):
  ``B_c(R) = g P b_b,c / (2 chi) * integral_{r0}^{R} exp(-2 k_c r) / r^2 dr``
  for vehicle lamps (closed form with the exponential integral E1), the
  ``1/r^2`` lamp fall-off times the backscattering coefficient ``b_b`` over
  the volume seen by the pixel, from ``r0`` = ``light_offset_m`` (where the
  lamp's beam enters the field of view) to the seabed; ``chi = 1.1`` converts
  ``b_b`` to the volume scattering function near 180 degrees (Boss & Pegau
  2001, Appl. Opt. 40:5503); ``g`` = ``backscatter``. Uniform light: the same
  without ``1/r^2`` from 0. So the veil grows with altitude and saturates.
* ``V(theta)``: ``cos^4`` natural vignetting of the lens, or a Gaussian lamp
  spot ``exp(-theta^2 / 2 sigma^2)``, or none.
* motion blur: the scene (not the lamps, which ride along) is smeared by a box
  of length ``speed * exposure_s`` along the image's vertical (the direction
  of travel) before lighting.
* sensor: shot noise ``N(S fw, S fw)`` electrons plus read noise, ``fw`` =
  ``full_well_e``; clipped to full scale; gamma 2.2 encoding; optional JPEG.

Invariants
----------
* With water "none", uniform unit light, no vignetting, no blur, noise or JPEG
  the pipeline is the identity on the (sRGB, uint8-valued) mosaic.
* Everything that does not depend on the cell -- angle maps, per-altitude
  light and veil maps -- is computed once and cached; randomness (noise)
  comes only from the generator the caller passes (seeded per cell).
"""

from __future__ import annotations

import io
import math
from functools import lru_cache

import numpy as np

GAMMA = 2.2
CHI = 1.1  # b_b = 2 pi chi beta(~180 deg); Boss & Pegau (2001)

# Downward irradiance attenuation coefficients K_d (1/m) of the Jerlov water types.
# Source: Jerlov, N. G. (1976), Marine Optics, 2nd ed., Elsevier, Table XXVII, p. 135
# (ocean types I..III, coastal types 1..9, written 1C..9C here).
WAVELENGTHS_NM = (400, 425, 450, 475, 500, 525, 550, 575, 600, 625, 650, 675, 700)
JERLOV_KD = {
    "I": (0.028, 0.022, 0.019, 0.018, 0.027, 0.043, 0.063, 0.089, 0.235, 0.305, 0.36, 0.42, 0.56),
    "IA": (0.038, 0.031, 0.026, 0.025, 0.032, 0.048, 0.067, 0.094, 0.24, 0.31, 0.37, 0.43, 0.57),
    "IB": (0.051, 0.042, 0.036, 0.033, 0.042, 0.054, 0.072, 0.099, 0.245, 0.315, 0.375, 0.435, 0.58),
    "II": (0.096, 0.081, 0.068, 0.062, 0.07, 0.076, 0.089, 0.115, 0.26, 0.335, 0.4, 0.465, 0.61),
    "III": (0.185, 0.16, 0.135, 0.116, 0.115, 0.116, 0.12, 0.148, 0.295, 0.375, 0.445, 0.52, 0.66),
    "1C": (0.51, 0.36, 0.25, 0.17, 0.14, 0.13, 0.12, 0.15, 0.3, 0.37, 0.45, 0.51, 0.65),
    "3C": (0.78, 0.54, 0.39, 0.29, 0.22, 0.2, 0.19, 0.21, 0.33, 0.4, 0.46, 0.56, 0.71),
    "5C": (1.1, 0.78, 0.56, 0.43, 0.36, 0.31, 0.3, 0.33, 0.4, 0.48, 0.54, 0.65, 0.8),
    "7C": (1.6, 1.2, 0.89, 0.71, 0.58, 0.49, 0.46, 0.46, 0.48, 0.54, 0.63, 0.78, 0.92),
    "9C": (2.4, 1.9, 1.6, 1.23, 0.99, 0.78, 0.63, 0.58, 0.6, 0.65, 0.76, 0.92, 1.1),
}
WATER_TYPES = tuple(JERLOV_KD)
# Camera bands: the table's wavelengths under each colour filter's main lobe.
RGB_BANDS_NM = ((600, 625, 650), (500, 525, 550, 575), (425, 450, 475))

# Particle backscattering b_bp(550 nm), 1/m. Jerlov's table has no scattering, so these are
# illustrative values rising with turbidity across the range measured from clear ocean
# (~1e-4) to coastal water (~1e-2 and more); see Stramski et al. (2004), Prog. Oceanogr.
# 61:27. Spectral shape lambda^-1; pure seawater adds b_bw = 0.5 * 0.00288 (lambda/500)^-4.32
# (Morel 1974, as in Mobley 1994, Light and Water, Table 3.8).
B_BP_550 = {
    "I": 0.0003,
    "IA": 0.0006,
    "IB": 0.001,
    "II": 0.002,
    "III": 0.004,
    "1C": 0.006,
    "3C": 0.01,
    "5C": 0.016,
    "7C": 0.024,
    "9C": 0.036,
}


def attenuation_rgb(water: str) -> np.ndarray:
    """(3,) band-averaged K_d (1/m) for R, G, B; zeros for water "none"."""
    if water == "none":
        return np.zeros(3)
    kd = dict(zip(WAVELENGTHS_NM, JERLOV_KD[water]))
    return np.array([np.mean([kd[w] for w in band]) for band in RGB_BANDS_NM])


def backscatter_rgb(water: str) -> np.ndarray:
    """(3,) backscattering coefficient b_b (1/m) for R, G, B; zeros for water "none"."""
    if water == "none":
        return np.zeros(3)
    out = []
    for band in RGB_BANDS_NM:
        lam = np.array(band, dtype=float)
        out.append(np.mean(0.5 * 0.00288 * (lam / 500) ** -4.32 + B_BP_550[water] * 550 / lam))
    return np.array(out)


def _box_kernel(length_px: float) -> np.ndarray:
    """Taps of a box of (fractional) length ``length_px`` sampled through linear interpolation."""
    m = int(math.ceil(length_px / 2)) + 1
    t = np.linspace(-length_px / 2, length_px / 2, 65)
    j = np.arange(-m, m + 1)[:, None]
    w = np.maximum(0.0, 1 - np.abs(j - t)).mean(axis=1)
    return w / w.sum()


class Optics:
    """Image formation for one (config, tile size); ``form(albedo, ...)`` -> uint8 tile.

    ``config`` is a :class:`~sim.world.camera_config.CameraConfig` (validated).
    """

    def __init__(self, config, tile_px: int) -> None:
        self.config = config
        self.tile_px = n = tile_px
        self.k = attenuation_rgb(config.water)
        self.b_b = backscatter_rgb(config.water) * config.backscatter
        half = math.tan(math.radians(config.fov_deg) / 2)
        x = (np.arange(n) - (n - 1) / 2) / (n / 2) * half  # tan of the angle, per pixel column/row
        tan_theta = np.hypot(x[:, None], x[None, :])
        self.cos_theta = 1 / np.sqrt(1 + tan_theta**2)  # (n, n)
        theta = np.arctan(tan_theta)
        if config.vignetting == "cos4":
            self.vignette = self.cos_theta**4
        elif config.vignetting == "gaussian":
            self.vignette = np.exp(-0.5 * (theta / math.radians(config.spot_sigma_deg)) ** 2)
        else:
            self.vignette = np.ones((n, n))
        self.half_tan = half
        self.light_maps = lru_cache(maxsize=64)(self._light_maps)

    def ground_m_per_px(self, altitude_m: float) -> float:
        return 2 * altitude_m * self.half_tan / self.tile_px

    def _light_maps(self, altitude_m: float) -> tuple[np.ndarray, np.ndarray]:
        """(gain, veil), each (n, n, 3): S = albedo * gain + veil at this altitude."""
        cfg = self.config
        r = (altitude_m / self.cos_theta)[..., None]  # range to the seabed, (n, n, 1)
        k = self.k
        transmit = np.exp(-2 * k * r)
        if cfg.lights == "vehicle":
            irradiance = cfg.light_power * self.cos_theta[..., None] / r**2
            r0 = min(cfg.light_offset_m, altitude_m)
            r0 = max(r0, 1e-3)
            # integral_{r0}^{R} exp(-2kr)/r^2 dr = e^{-2k r0}/r0 - e^{-2kR}/R - 2k (E1(2k r0) - E1(2k R))
            from scipy import special  # here, not at import: `corobot sim --help` needs WATER_TYPES only

            kk = np.broadcast_to(2 * k, r.shape[:2] + (3,))
            with np.errstate(invalid="ignore"):
                tail = np.where(
                    kk > 0,
                    kk * (special.exp1(np.maximum(kk * r0, 1e-300)) - special.exp1(np.maximum(kk * r, 1e-300))),
                    0.0,
                )
            integral = np.exp(-kk * r0) / r0 - np.exp(-kk * r) / r - tail
            veil = cfg.light_power * self.b_b / (2 * CHI) * np.maximum(integral, 0)
        else:
            irradiance = np.full(r.shape, cfg.light_power)
            with np.errstate(invalid="ignore", divide="ignore"):
                path = np.where(k > 0, (1 - np.exp(-2 * k * r)) / (2 * np.where(k > 0, k, 1)), r)
            veil = cfg.light_power * self.b_b / (2 * CHI) * path
        v = self.vignette[..., None]
        gain, veil = irradiance * transmit * v, veil * v
        gain.flags.writeable = veil.flags.writeable = False
        return gain, veil

    def form(
        self, albedo_srgb: np.ndarray, *, altitude_m: float, speed_mps: float, rng: np.random.Generator | None
    ) -> np.ndarray:
        """(n, n, 3) float sRGB mosaic, values 0..255 -> (n, n, 3) uint8 camera image."""
        cfg = self.config
        lin = (albedo_srgb / 255.0) ** GAMMA
        blur_px = abs(speed_mps) * cfg.exposure_s / self.ground_m_per_px(altitude_m)
        if blur_px > 1e-3:
            from scipy import ndimage

            lin = ndimage.convolve1d(lin, _box_kernel(min(blur_px, 4 * self.tile_px)), axis=0, mode="nearest")
        gain, veil = self.light_maps(float(altitude_m))
        signal = lin * gain + veil
        if cfg.noise and rng is not None:
            electrons = np.clip(signal, 0, 1) * cfg.full_well_e
            electrons = (
                electrons
                + np.sqrt(electrons) * rng.standard_normal(electrons.shape)
                + cfg.read_noise_e * rng.standard_normal(electrons.shape)
            )
            signal = electrons / cfg.full_well_e
        tile = np.rint(255.0 * np.clip(signal, 0, 1) ** (1 / GAMMA)).astype(np.uint8)
        if cfg.jpeg_quality is not None:
            tile = jpeg_round_trip(tile, cfg.jpeg_quality)
        return tile


def jpeg_round_trip(tile: np.ndarray, quality: int) -> np.ndarray:
    """Encode ``tile`` as JPEG at ``quality`` with Pillow and decode it again (uint8, same shape)."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(tile).save(buf, format="JPEG", quality=int(quality))
    buf.seek(0)
    with Image.open(buf) as im:
        return np.asarray(im.convert("RGB"))
