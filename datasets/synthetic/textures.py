"""Procedural, tileable noise textures (values 0..1) for soil, concrete and steel."""

from __future__ import annotations

import numpy as np


def fractal_noise(rng: np.random.Generator, size: int | tuple[int, int], exponent: float,
                  low_cut: float = 1.0) -> np.ndarray:
    """Tileable noise (``size x size`` or ``size = (h, w)``) with a 1/f^exponent spectrum, 0..1 float32.

    White noise filtered in the Fourier domain is periodic by construction, so the texture
    tiles without seams. Frequencies count cycles along the longer side (isotropic blobs);
    those below ``low_cut`` are removed.
    """
    h, w = (size, size) if isinstance(size, int) else size
    longest = max(h, w)
    r = np.hypot(np.fft.fftfreq(h)[:, None] * longest, np.fft.rfftfreq(w)[None, :] * longest)
    # the filter is symmetric in frequency, so the real FFT gives the same field at half the cost
    spectrum = np.fft.rfft2(rng.standard_normal((h, w)))
    spectrum *= np.where(r >= low_cut, np.maximum(r, 1.0) ** -exponent, 0.0)
    img = np.fft.irfft2(spectrum, s=(h, w))
    lo, hi = np.percentile(img, [1, 99])
    return np.clip((img - lo) / (hi - lo), 0, 1).astype(np.float32)


def uniform_field(rng: np.random.Generator, shape: tuple[int, int], exponent: float) -> np.ndarray:
    """Noise of ``shape`` with a uniform 0..1 marginal (ranks) and blobs of up to ~1/16 of it.

    Frequencies below 16 cycles along the longer side are cut, so any large window keeps a
    nearly uniform marginal (a hole probability p then removes about p of the pixels) while
    holes come in clumps.
    """
    img = fractal_noise(rng, shape, exponent, low_cut=16.0)
    ranks = np.empty(img.size, np.float32)
    ranks[np.argsort(img, axis=None)] = (np.arange(img.size) + 0.5) / img.size
    return ranks.reshape(shape)


def speck_field(rng: np.random.Generator, size: int, cycles: float, coverage: float) -> np.ndarray:
    """Tileable specks (``size x size``, float32 in -1..1, 0 between specks): stones, clods, aggregate.

    Band-limited noise from ``cycles`` per tile upwards; the ``coverage`` fraction of texels where
    it is strongest become specks, light or dark by its sign, with a steep edge (a corner for a
    feature detector, which smooth 1/f noise never gives).
    """
    g = fractal_noise(rng, size, 0.5, low_cut=cycles) - 0.5
    q = np.quantile(np.abs(g), 1 - coverage)
    return (np.sign(g) * np.clip((np.abs(g) - q) / (0.25 * q), 0, 1)).astype(np.float32)


def mip_stack(tile: np.ndarray, levels: int) -> np.ndarray:
    """``(levels, N, N)``: ``tile`` (``N x N``, N a power of two) averaged over 2^l x 2^l texel blocks
    at level l, each block's mean repeated over the block, so that every level is read with the
    texel index of level 0."""
    n = tile.shape[0]
    if levels < 2 or n % (1 << (levels - 1)):
        raise ValueError(f"mip_stack: {levels} levels need a side divisible by {1 << (levels - 1)}, got {n}")
    out = np.empty((levels, n, n), np.float32)
    for level in range(levels):
        b = 1 << level
        means = tile.reshape(n // b, b, n // b, b).mean(axis=(1, 3))
        out[level] = np.repeat(np.repeat(means, b, axis=0), b, axis=1)
    return out
