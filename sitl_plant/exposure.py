"""What the sensor makes of the light: lighting changes, vignetting, gain, auto exposure, noise.

Grey levels of the rendered scene are *radiance* in the sensor's units at gain 1 under the
case's first light (the ground 40-110, white paint 255). A pixel reads
``gain * light(t) * vignette(u, v) * radiance``, plus shot noise (Poisson: ``full_well_e``
electrons fill a pixel at grey 255, so its s.d. is ``sqrt(grey * 255 / full_well_e)`` grey
levels) and read noise, rounded and clipped to 0-255 as an 8-bit sensor clips it. Auto exposure
meters each frame's mean and moves the gain a share of the way towards the first frame's mean
(log scale), as a camera's AE loop does over a few frames after a cloud passes.

A frame's Gaussian draws come from a :class:`NoisePool`: one seeded bank of standard normal
samples, read from a random offset each frame. numpy draws a normal sample in ~16 ns here, 1.3 ms
for a 320 x 240 frame and 5 ms for 640 x 480, which alone would take a third of a lockstep frame's
budget; a slice of the bank takes 0.06 ms.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["light_at", "vignette", "AutoExposure", "NoisePool", "sensor_noise"]

_GAIN_RANGE = (1 / 16, 16.0)


def light_at(steps: tuple[tuple[float, float], ...], time_s: float) -> float:
    """The scene's brightness factor at ``time_s`` (s): 1 before the first ``(time_s, factor)``
    step, then each step's factor from its time on."""
    factor = 1.0
    for start_s, value in steps:
        if time_s >= start_s:
            factor = value
    return factor


def vignette(width_px: int, height_px: int, cx_px: float, cy_px: float, corner_loss: float) -> np.ndarray:
    """Relative illumination (H, W) float32: 1 on the optical axis, ``1 - corner_loss`` at the
    image corner farthest from it, falling with the square of the radius between."""
    vs, us = np.mgrid[0:height_px, 0:width_px].astype(np.float32)
    r2 = (us - cx_px) ** 2 + (vs - cy_px) ** 2
    corners = [(x - cx_px) ** 2 + (y - cy_px) ** 2 for x in (0, width_px - 1) for y in (0, height_px - 1)]
    return (1.0 - corner_loss * r2 / max(corners)).astype(np.float32)


class AutoExposure:
    """A camera's exposure loop: ``gain`` (1 at the start) moves ``speed`` (0-1) of the way, on a
    log scale, from the metered mean grey towards the target (the first metered frame's mean)."""

    def __init__(self, speed: float):
        self.speed = speed
        self.gain = 1.0
        self.target: float | None = None

    def meter(self, image: np.ndarray) -> None:
        """Meter one output frame (mono8) and set the gain for the next."""
        mean = max(float(image.mean()), 1.0)
        if self.target is None:
            self.target = mean
            return
        gain = self.gain * math.exp(self.speed * math.log(self.target / mean))
        self.gain = min(max(gain, _GAIN_RANGE[0]), _GAIN_RANGE[1])


class NoisePool:
    """Standard normal samples (float32) for frames: ``size`` drawn once from ``seed``, and each
    frame's a contiguous slice at an offset its own rng draws. Within a frame the samples are
    independent; two frames share samples only when their slices overlap (for a frame of n
    pixels, with probability ~2 n / size: 4 % at 320 x 240), and then as a copy shifted by a
    random number of pixels, which no detector can tell from fresh noise."""

    def __init__(self, seed: int = 0, size: int = 1 << 22):
        self.samples = np.random.default_rng(seed).standard_normal(size, dtype=np.float32)

    def normal(self, shape: tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
        """Standard normal samples of ``shape`` (a read-only view of the bank), placed by ``rng``."""
        n = int(np.prod(shape))
        if n > self.samples.size:
            raise ValueError(f"a frame of {n} pixels needs a pool larger than {self.samples.size}")
        start = int(rng.integers(0, self.samples.size - n + 1))
        return self.samples[start : start + n].reshape(shape)


def sensor_noise(image: np.ndarray, full_well_e: float, read_noise: float, normal: np.ndarray) -> np.ndarray:
    """``image`` (grey levels, float32) with shot noise (``full_well_e`` > 0 electrons make grey
    255: a pixel's s.d. is ``sqrt(grey * 255 / full_well_e)``, the Gaussian limit of Poisson) and
    read noise (``read_noise`` grey levels s.d.), drawn together from ``normal`` (standard normal
    samples of the image's shape)."""
    variance = np.clip(image, 0, None) * np.float32(255.0 / full_well_e) + np.float32(read_noise**2)
    return image + np.sqrt(variance) * normal
