"""What a webcam does to the light: illumination, vignetting, blur, noise, gamma, JPEG.

The image model, per pixel (u, v) and channel::

    I = white_level * gain(u, v) * radiance            (linear, grey levels)
    gain = illumination(x, y) * vignetting(u, v) * (1 + fixed-pattern)
    illumination(x, y) = 1 + g_x x + g_y y              (floor point (x, y) m seen at the pixel)
    vignetting(u, v) = 1 - vignetting * (r / r_corner)^2
    I_blurred = Gaussian(psf_sigma) * I                 (lens blur)
    I_noisy = I_blurred + N(0, read_noise^2 + shot_noise^2 * I_blurred / 255)
    out = 255 * (I_noisy / 255)^(1 / gamma)             (then optional JPEG)

Motion blur is not an image-wide effect: the renderer averages each robot over its motion during
the exposure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from testbed.errors import ConfigurationError


@dataclass(frozen=True)
class Effects:
    """Image effects of the synthetic camera (grey levels are 0-255).

    Attributes:
        white_level: grey level of a perfect white at the brightest point.
        illumination_gradient: (g_x, g_y), relative brightness change per metre on the floor.
        vignetting: relative darkening in the image corners (0 = none).
        fixed_pattern: standard deviation of the per-pixel gain (photo-response non-uniformity).
        psf_sigma: standard deviation of the lens blur (px); 0 = none.
        read_noise: signal-independent noise (grey levels, s.d.).
        shot_noise: signal-dependent noise at full scale (grey levels, s.d. at 255); the variance
            grows linearly with the signal, as photon noise does.
        gamma: output gamma (1 = linear).
        motion_blur: average each robot over its motion during the exposure.
        jpeg_quality: 0 = no compression, else the JPEG quality 1-100 (webcams stream MJPEG).
        colour: BGR (H, W, 3) images instead of grey (H, W).
    """

    white_level: float = 235.0
    illumination_gradient: tuple[float, float] = (0.10, -0.06)
    vignetting: float = 0.25
    fixed_pattern: float = 0.005
    psf_sigma: float = 0.6
    read_noise: float = 1.0
    shot_noise: float = 2.5
    gamma: float = 1.0
    motion_blur: bool = True
    jpeg_quality: int = 0
    colour: bool = False

    def __post_init__(self) -> None:
        checks = [
            ("white_level", 1 <= self.white_level <= 255, "in [1, 255]"),
            ("vignetting", 0 <= self.vignetting < 1, "in [0, 1)"),
            ("fixed_pattern", 0 <= self.fixed_pattern < 0.2, "in [0, 0.2)"),
            ("psf_sigma", 0 <= self.psf_sigma <= 5, "in [0, 5] px"),
            ("read_noise", 0 <= self.read_noise <= 50, "in [0, 50] grey levels"),
            ("shot_noise", 0 <= self.shot_noise <= 50, "in [0, 50] grey levels"),
            ("gamma", 0.2 <= self.gamma <= 5, "in [0.2, 5]"),
            ("jpeg_quality", isinstance(self.jpeg_quality, (int, np.integer)) and 0 <= self.jpeg_quality <= 100,
             "an integer 0 (off) to 100"),
        ]
        for name, ok, allowed in checks:
            if not ok:
                raise ConfigurationError(f"camera effect {name} = {getattr(self, name)!r} must be {allowed}")
        if len(self.illumination_gradient) != 2:
            raise ConfigurationError("camera effect illumination_gradient must be [g_x, g_y] (1/m)")

    @classmethod
    def ideal(cls, colour: bool = False) -> "Effects":
        """No noise, no blur, no shading: the geometry alone (for tests and calibration checks)."""
        return cls(illumination_gradient=(0.0, 0.0), vignetting=0.0, fixed_pattern=0.0, psf_sigma=0.0,
                   read_noise=0.0, shot_noise=0.0, motion_blur=False, colour=colour)

    @property
    def has_noise(self) -> bool:
        return self.read_noise > 0 or self.shot_noise > 0

    def noise_sigma(self, level: np.ndarray) -> np.ndarray:
        """Noise standard deviation (grey levels) at the given linear grey level(s)."""
        return np.sqrt(self.read_noise ** 2 + self.shot_noise ** 2 * np.asarray(level, dtype=float) / 255.0)


def gain_map(camera, effects: Effects, seed: int, smooth: np.ndarray | None = None) -> np.ndarray:
    """Relative gain (H, W) float32 of illumination, vignetting and fixed-pattern noise;
    ``smooth``: :func:`smooth_gain` of the same camera and effects, if already drawn."""
    gain = smooth_gain(camera, effects) if smooth is None else smooth.copy()
    if effects.fixed_pattern > 0:
        h, w = gain.shape
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xF1ED]))
        gain *= (1.0 + effects.fixed_pattern * rng.standard_normal((h, w))).astype(np.float32)
    return np.maximum(gain, 0.0).astype(np.float32)


def smooth_gain(camera, effects: Effects) -> np.ndarray:
    """The seed-free part (H, W) float32 of :func:`gain_map`: illumination and vignetting."""
    w, h = camera.width, camera.height
    step = 8
    us = np.arange(0, w + step, step, dtype=float)
    vs = np.arange(0, h + step, step, dtype=float)
    uu, vv = np.meshgrid(us, vs)
    pix = np.column_stack([uu.ravel(), vv.ravel()])
    gx, gy = effects.illumination_gradient
    if gx or gy:
        floor = camera.pixel_to_plane(pix, 0.0)
        illum = 1.0 + gx * floor[:, 0] + gy * floor[:, 1]
    else:
        illum = np.ones(len(pix))
    cx, cy = camera.camera_matrix[0, 2], camera.camera_matrix[1, 2]
    r_corner = math.hypot(max(cx, w - 1 - cx), max(cy, h - 1 - cy))
    r2 = ((pix[:, 0] - cx) ** 2 + (pix[:, 1] - cy) ** 2) / r_corner ** 2
    coarse = (illum * (1.0 - effects.vignetting * r2)).reshape(uu.shape).astype(np.float32)
    # Sample (i, j) of the coarse grid sits at pixel (step*j, step*i); map it onto the full grid.
    m = np.array([[1.0 / step, 0, 0], [0, 1.0 / step, 0]], dtype=np.float64)
    return cv2.warpAffine(coarse, m, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REPLICATE)


class NoiseSource:
    """Signal-dependent noise without drawing a million random numbers per frame.

    One buffer of unit normal samples (twice the image size, int16 in 1/256 units) is drawn at
    construction; each frame reads a window starting at a pseudo-random offset, so a pixel's
    noise is independent from frame to frame. The renderer's compiled kernels
    (:func:`~testbed.camera.compositing.finish_patches`) read the same windows with the model's
    exact standard deviation; :meth:`apply` is the whole-frame NumPy/OpenCV version (standard
    deviation from a table in 1/8 grey levels), kept as their reference.
    """

    UNIT = 256  # int16 units per standard deviation
    SIGMA_SCALE = 8  # look-up table units per grey level

    def __init__(self, shape: tuple[int, ...], effects: Effects, seed: int, buffer: np.ndarray | None = None) -> None:
        self.shape = shape
        self.size = int(np.prod(shape))
        self.seed = int(seed)
        if buffer is not None:  # the samples of an earlier source of the same shape and seed (static_cache)
            if buffer.shape != (2 * self.size,) or buffer.dtype != np.int16:
                raise ValueError(f"noise buffer {buffer.shape} {buffer.dtype} does not fit shape {shape}")
            self._buffer = buffer
        else:
            self._buffer = self.unit_samples(self.size, self.seed)
        sigma = effects.noise_sigma(np.arange(256)) * self.SIGMA_SCALE
        self._sigma_lut = np.clip(np.round(sigma), 0, 32767).astype(np.int16)
        self._scale = 1.0 / (self.UNIT * self.SIGMA_SCALE)
        self._work: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    @classmethod
    def unit_samples(cls, size: int, seed: int) -> np.ndarray:
        """The (2 * size,) int16 unit normal samples (UNIT per standard deviation) of ``seed``."""
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5E55]))
        unit = rng.standard_normal(2 * size, dtype=np.float32)
        unit *= cls.UNIT  # in place: the same float32 products as ``unit * UNIT``
        np.rint(unit, out=unit)
        np.clip(unit, -32767, 32767, out=unit)
        return unit.astype(np.int16)

    def offset(self, frame_index: int) -> int:
        """Window offset for a frame: a fixed hash of (seed, index), so any frame renders alike."""
        z = (self.seed * 0x9E3779B97F4A7C15 + int(frame_index) * 0xBF58476D1CE4E5B9 + 0x94D049BB133111EB)
        z &= 0xFFFFFFFFFFFFFFFF
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & 0xFFFFFFFFFFFFFFFF
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & 0xFFFFFFFFFFFFFFFF
        z ^= z >> 31
        return int(z % self.size)

    def sigma_map(self, image: np.ndarray) -> np.ndarray:
        """Standard deviation map (int16, look-up units) of a uint8 image (the static background)."""
        return cv2.LUT(image, self._sigma_lut)

    def apply(self, image16: np.ndarray, frame_index: int, sigma_map: np.ndarray,
              touched: list[tuple[int, int, int, int]] = ()) -> np.ndarray:
        """Add the noise of frame ``frame_index`` to an int16 image in place; return it as uint8.

        ``sigma_map`` holds the noise level of the static background; the regions ``touched``
        (row0, row1, col0, col1) were redrawn, so their level is looked up from ``image16``
        there (and restored afterwards). Work buffers are kept between frames: allocating
        fresh megabyte arrays costs more than the arithmetic.
        """
        if self._work is None:
            self._work = (np.empty(self.shape, np.uint8), np.empty(self.shape, np.int16),
                          np.empty(self.shape, np.int16))
        image8, sigma_buffer, noise = self._work
        saved = []
        if len(touched) > 12:
            # Many robots: one look-up over the whole frame is cheaper than one per robot.
            np.clip(image16, 0, 255, out=image16)
            np.copyto(image8, image16, casting="unsafe")
            sigma_map = cv2.LUT(image8, self._sigma_lut, dst=sigma_buffer)
            touched = ()
        for r0, r1, c0, c1 in touched:
            region = image16[r0:r1, c0:c1]
            saved.append(sigma_map[r0:r1, c0:c1].copy())
            sigma_map[r0:r1, c0:c1] = self._sigma_lut[np.clip(region, 0, 255)]
        o = self.offset(frame_index)
        unit = self._buffer[o:o + self.size].reshape(self.shape)
        cv2.multiply(unit, sigma_map, dst=noise, scale=self._scale, dtype=cv2.CV_16S)
        # Restore in reverse order: overlapping regions then end with the background's levels.
        for (r0, r1, c0, c1), old in reversed(list(zip(touched, saved))):
            sigma_map[r0:r1, c0:c1] = old
        cv2.add(image16, noise, dst=image16)
        np.clip(image16, 0, 255, out=image16)
        return image16.astype(np.uint8)

    @property
    def nbytes(self) -> int:
        return self._buffer.nbytes

    @property
    def unit_buffer(self) -> np.ndarray:
        """The unit normal samples (2 * size,) int16, UNIT per standard deviation (read-only use)."""
        return self._buffer

    @property
    def sigma_lut(self) -> np.ndarray:
        """Noise standard deviation (256,) int16 per linear grey level, SIGMA_SCALE per grey level."""
        return self._sigma_lut

    @property
    def scale(self) -> float:
        """Grey levels per unit of ``unit_buffer * sigma_lut``."""
        return self._scale


def gamma_lut(gamma: float) -> np.ndarray | None:
    """uint8 look-up table for the output gamma, or None for gamma 1."""
    if abs(gamma - 1.0) < 1e-9:
        return None
    x = np.arange(256) / 255.0
    return np.clip(np.round(255.0 * x ** (1.0 / gamma)), 0, 255).astype(np.uint8)


def jpeg_roundtrip(image: np.ndarray, quality: int) -> np.ndarray:
    """The image after JPEG compression at ``quality`` (1-100) and decompression."""
    ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # pragma: no cover - OpenCV always has a JPEG encoder
        raise RuntimeError("JPEG encoding failed")
    flags = cv2.IMREAD_GRAYSCALE if image.ndim == 2 else cv2.IMREAD_COLOR
    return cv2.imdecode(data, flags)
