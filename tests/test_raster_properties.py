"""Rasterization (a), (b) and (c) of mapping/raster.py on seeded random clouds (issue 15, item 3).

(a) ``rasterize_features``: mean feature per cell, then the classifier; (b) ``rasterize_scores``:
running sums of the points' class scores; (c) ``rasterize_majority``: per point, the count of its
class in its cell, then the largest count. (a) and (b) are one rule computed two ways (the
classifier is affine); (c) is another rule (votes, not mean scores), so what the three share
depends on the scores:

1. One-hot scores (the label source; ``mapping.pipeline`` feeds (c) each point's argmax): (b)'s
   sums are then each class's point count in the cell, and (b) and (c) both take the largest count,
   the smaller id on a tie (``np.argmax``'s first index; (c)'s key ``(count, -id)``). So (b) == (c)
   in every cell, ties and empty cells included. The counts are exact in float32 (below 2**24).
   Unweighted only: weighted (b) counts weight and (c) has no weights.
2. One-hot features with the identity classifier: (a)'s mean feature is the class shares
   ``count / n`` of the cell (float32 division is monotone, equal counts give equal shares), so
   (a) == (c) in every cell as well.
3. Any features and affine classifier: (a) == (b) in every cell (the wider case is
   test_mapping.py's), and (c) on the points' argmax classes equals them in every cell whose points
   all have the same class: when every point's score vector is largest at ``k``, so is their mean.
   The points are drawn with a margin of at least ``MARGIN`` between their best and second score,
   so that float32 sums cannot reorder the two. In the other cells (c) may differ, and does on some.

Every cloud has points on cell edges (float32 multiples of the resolution: all three must put them
in the same cell), points at ``z = +-h0`` (outside the band in all three) and points outside the
grid, split into a random number of chunks (keyframes).
"""

from __future__ import annotations

import numpy as np
import pytest

from core.classes import UNKNOWN
from mapping.raster import GridSpec, rasterize_features, rasterize_majority, rasterize_scores

H0 = 0.5
MARGIN = 0.05
# (seed, points, resolution, classes): from one point to 30,000, sparse clouds (ties common)
# to dense ones
CASES = [
    (10, 1, 0.05, 4),
    (1, 7, 0.05, 4),
    (2, 60, 0.1, 2),
    (3, 300, 0.05, 4),
    (4, 1_000, 0.25, 3),
    (5, 2_500, 0.05, 4),
    (6, 5_000, 0.1, 6),
    (7, 12_000, 0.05, 4),
    (8, 30_000, 0.1, 4),
    (9, 30_000, 0.25, 2),
]


def random_cloud(seed: int, n: int, res: float, k: int):
    """Points (float32), labels with spatial structure (a class per region, 30 % noise), chunk
    boundaries and a grid that leaves some points outside."""
    rng = np.random.default_rng(seed)
    cells_across = max(2, int(np.sqrt(n / rng.uniform(0.5, 6.0))))  # 0.5 to 6 points per cell
    side = cells_across * res
    points = np.column_stack(
        [rng.uniform(0, side, n), rng.uniform(0, side, n), rng.uniform(-1.2 * H0, 1.2 * H0, n)]
    ).astype(np.float32)
    edge = rng.random(n) < 0.1  # on a cell edge in x or y (as float32 rounds the multiple)
    axis = rng.integers(0, 2, n)
    points[edge, axis[edge]] = (rng.integers(0, cells_across, edge.sum()) * res).astype(np.float32)
    band_edge = rng.random(n) < 0.03
    points[band_edge, 2] = np.float32(H0) * rng.choice([-1, 1], band_edge.sum())
    region = (points[:, 0] // (side / 3)).astype(int) * 3 + (points[:, 1] // (side / 3)).astype(int)
    labels = np.where(rng.random(n) < 0.7, region % k, rng.integers(0, k, n))
    # a grid a little off the cloud's own: points beyond its border count nowhere
    spec = GridSpec.covering(points[:, :2], res, margin=0)
    trim = rng.integers(0, 2, 2) if n >= 10 else (0, 0)
    spec = GridSpec(spec.origin, res, (max(1, spec.shape[0] - trim[0]), max(1, spec.shape[1] - trim[1])))
    cuts = np.sort(rng.choice(np.arange(1, n), size=min(n - 1, int(rng.integers(0, 9))), replace=False))
    return points, labels.astype(np.int64), spec, np.split(np.arange(n), cuts)


def scores_with_argmax(rng: np.random.Generator, labels: np.ndarray, k: int, c: int):
    """Features ``(n, c)`` (float16 values, as the pipeline stores them) and a classifier ``W, b``
    whose scores ``W f + b`` are largest at each point's label by at least ``MARGIN``: random
    points are drawn and those whose argmax is not their label, or with a smaller margin, redrawn."""
    W, b = rng.normal(size=(k, c)).astype(np.float32), rng.normal(size=k).astype(np.float32)
    features = np.zeros((len(labels), c), np.float32)
    todo = np.arange(len(labels))
    while len(todo):
        f = rng.normal(size=(len(todo), c)).astype(np.float16).astype(np.float32)
        s = f.astype(np.float64) @ W.T + b
        top = np.sort(s, axis=1)
        ok = (s.argmax(axis=1) == labels[todo]) & (top[:, -1] - top[:, -2] >= MARGIN)
        features[todo[ok]] = f[ok]
        todo = todo[~ok]
    return features, W, b


def counts_per_cell(points: np.ndarray, labels: np.ndarray, spec: GridSpec, k: int) -> np.ndarray:
    """``(cells, k)`` point counts of each class per cell (numpy, for the checks)."""
    idx, keep = spec.flat_index(points, H0)
    counts = np.zeros((spec.size, k), np.int64)
    np.add.at(counts, (idx, labels[keep]), 1)
    return counts


@pytest.mark.parametrize(("seed", "n", "res", "k"), CASES)
def test_one_hot_scores_give_the_majority_in_all_three(seed, n, res, k) -> None:
    """Properties 1 and 2: (a) == (b) == (c) exactly, every cell, when scores are one-hot."""
    points, labels, spec, parts = random_cloud(seed, n, res, k)
    onehot = np.eye(k, dtype=np.float32)[labels]
    c = rasterize_majority(((points[i], labels[i]) for i in parts), spec, k, H0)
    b = rasterize_scores(((points[i], onehot[i], None) for i in parts), spec, k, H0).classes()
    eye, zero = np.eye(k, dtype=np.float32), np.zeros(k, np.float32)
    a, _ = rasterize_features(
        ((points[i], onehot[i].astype(np.float16), None) for i in parts), spec, eye, zero, H0
    )
    np.testing.assert_array_equal(b, c)
    np.testing.assert_array_equal(a, c)
    # the truth, from the counts: largest count, smaller id on ties, UNKNOWN where nothing fell
    counts = counts_per_cell(points, labels, spec, k)
    expected = np.where(counts.sum(axis=1) > 0, counts.argmax(axis=1), UNKNOWN).reshape(spec.shape)
    np.testing.assert_array_equal(c, expected)
    assert (c != UNKNOWN).any()


@pytest.mark.parametrize(("seed", "n", "res", "k"), CASES)
def test_any_classifier_gives_the_majority_where_a_cell_is_unanimous(seed, n, res, k) -> None:
    """Property 3: (a) == (b) everywhere; (c) == (a) in every unanimous cell."""
    points, labels, spec, parts = random_cloud(seed, n, res, k)
    features, W, b = scores_with_argmax(np.random.default_rng(1000 + seed), labels, k, c=8)
    scores = features @ W.T + b
    assert (scores.argmax(axis=1) == labels).all()
    a, _ = rasterize_features(((points[i], features[i], None) for i in parts), spec, W, b, H0)
    sums = rasterize_scores(((points[i], scores[i], None) for i in parts), spec, k, H0).classes()
    majority = rasterize_majority(((points[i], scores[i].argmax(axis=1)) for i in parts), spec, k, H0)
    np.testing.assert_array_equal(a, sums)
    np.testing.assert_array_equal(a == UNKNOWN, majority == UNKNOWN)
    counts = counts_per_cell(points, labels, spec, k)
    observed = counts.sum(axis=1)
    unanimous = ((counts.max(axis=1) == observed) & (observed > 0)).reshape(spec.shape)
    np.testing.assert_array_equal(a[unanimous], majority[unanimous])
    if n >= 1_000:  # the property is exercised on many cells, and is not the whole story
        assert (unanimous & (observed.reshape(spec.shape) >= 2)).sum() >= 10
        assert (a != majority).any()
