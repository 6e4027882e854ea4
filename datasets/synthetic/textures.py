"""Procedural, tileable noise textures (values 0..1) for soil, concrete and steel."""

from __future__ import annotations

import numpy as np


def fractal_noise(rng: np.random.Generator, size: int, exponent: float, low_cut: float = 1.0) -> np.ndarray:
    """Tileable ``size x size`` noise with a 1/f^exponent spectrum, rescaled to 0..1 (float32).

    White noise filtered in the Fourier domain is periodic by construction, so the texture
    tiles without seams.
    """
    f = np.fft.fftfreq(size) * size
    r = np.hypot(f[:, None], f[None, :])
    spectrum = np.fft.fft2(rng.standard_normal((size, size)))
    spectrum *= np.where(r >= low_cut, np.maximum(r, 1.0) ** -exponent, 0.0)
    img = np.real(np.fft.ifft2(spectrum))
    lo, hi = np.percentile(img, [1, 99])
    return np.clip((img - lo) / (hi - lo), 0, 1).astype(np.float32)


def uniform_field(rng: np.random.Generator, shape: tuple[int, int], exponent: float) -> np.ndarray:
    """Noise of ``shape`` with a uniform 0..1 marginal (ranks) and blobs of up to ~1/16 of it.

    Frequencies below 16 cycles per side are cut, so any large window keeps a nearly uniform
    marginal (a hole probability p then removes about p of the pixels) while holes come in clumps.
    """
    size = int(2 ** np.ceil(np.log2(max(shape))))
    img = fractal_noise(rng, size, exponent, low_cut=16.0)[: shape[0], : shape[1]]
    ranks = np.empty(img.size, np.float32)
    ranks[np.argsort(img, axis=None)] = (np.arange(img.size) + 0.5) / img.size
    return ranks.reshape(shape)
