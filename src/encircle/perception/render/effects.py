"""Camera effects on a rendered frame: exposure, white balance and gamma jitter, occasional blur or motion
blur, sensor noise."""

from __future__ import annotations

from typing import cast

import cv2
import numpy as np


def tone(f: np.ndarray, gain: float, wb: np.ndarray, gamma: float) -> np.ndarray:
    """Gain, white balance and gamma of a float32 frame (float64 out)."""
    f = f * gain * wb[None, None, :]
    return 255.0 * np.power(np.clip(f / 255.0, 0, 1), gamma)


def motion_kernel(rng: np.random.Generator) -> np.ndarray:
    """A short line kernel at a random angle (a little motion blur)."""
    k = int(rng.integers(3, 6))
    ker = np.zeros((k, k), np.float32)
    ker[k // 2, :] = 1.0 / k
    M = cv2.getRotationMatrix2D((k / 2 - 0.5, k / 2 - 0.5), float(rng.uniform(0, 180)), 1.0)
    ker = cast(np.ndarray, cv2.warpAffine(ker, M, (k, k)))  # float32 in, float32 out (cv2's stubs: int or float)
    ker /= ker.sum() + 1e-9
    return ker


def camera_effects(img: np.ndarray, rng: np.random.Generator, strength: float = 1.0) -> np.ndarray:
    """The reference (numpy) effects; :func:`encircle.perception.render.compiled.camera_effects_compiled`
    makes the same draws of ``rng`` and the same image to rounding."""
    f: np.ndarray = img.astype(np.float32)  # cv2 returns its MatLike arrays into it
    gain = rng.uniform(0.8, 1.2) ** strength
    wb = rng.uniform(0.93, 1.07, 3) ** strength
    gamma = rng.uniform(0.85, 1.15) ** strength
    f = tone(f, gain, wb, gamma)
    if rng.random() < 0.5:
        f = cv2.GaussianBlur(f, (0, 0), rng.uniform(0.4, 1.0))
    if rng.random() < 0.1:  # a little motion blur
        f = cv2.filter2D(f, -1, motion_kernel(rng))
    sigma = rng.uniform(1.0, 5.0) * strength
    f = f + rng.normal(0.0, sigma, f.shape).astype(np.float32)
    return np.clip(f, 0, 255).astype(np.uint8)
