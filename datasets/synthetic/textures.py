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


def mip_pyramid(tile: np.ndarray, levels: int) -> np.ndarray:
    """``tile`` (``N x N``, N a power of two) and its block means, flat: level l (side N / 2^l, each
    texel the mean of a 2^l x 2^l block of the tile) starts at ``mip_offset(N, l)``. Small enough
    (4/3 of the tile) to stay in the cache where a full-size copy per level would not."""
    n = tile.shape[0]
    if levels < 2 or n % (1 << (levels - 1)):
        raise ValueError(f"mip_pyramid: {levels} levels need a side divisible by {1 << (levels - 1)}, "
                         f"got {n}")
    parts = [tile.astype(np.float32)]
    for _ in range(1, levels):
        m = parts[-1].shape[0] // 2
        parts.append(parts[-1].reshape(m, 2, m, 2).mean(axis=(1, 3)))
    return np.concatenate([p.ravel() for p in parts]).astype(np.float32)


def mip_offset(n: int, level: int) -> int:
    """Where level ``level`` of an ``n x n`` tile's ``mip_pyramid`` starts."""
    return sum((n >> k) ** 2 for k in range(level))
