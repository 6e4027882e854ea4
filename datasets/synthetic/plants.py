"""Cabbage plants on the beds: rosettes of bent leaves whose size follows the growth stage.

Seedlings (7 days) leave most of the bed bare; at 28 days the outer leaves of the two rows
cover the bed edges and reach a few centimetres over the furrows. ``plant_spread`` scales
the rosette radius (1.5 at 28 days: leaves well into the furrows).
"""

from __future__ import annotations

import numpy as np

from datasets.synthetic.layout import Layout
from datasets.synthetic.mesh import LEAF, PLANT, Mesh

#: growth stage (days) -> (rosette radius m, leaves, green (R, G, B))
STAGES: dict[int, tuple[float, int, tuple[int, int, int]]] = {
    7: (0.05, 4, (120, 160, 60)),
    10: (0.08, 5, (105, 155, 55)),
    14: (0.13, 6, (90, 145, 55)),
    21: (0.23, 8, (75, 135, 55)),
    28: (0.35, 10, (65, 125, 55)),
}
_GOLDEN = np.pi * (3 - np.sqrt(5))


def plant_positions(layout: Layout, rng: np.random.Generator) -> np.ndarray:
    """(N, 2) plant centres: ``plant_rows`` rows per bed at ``plant_spacing``, some missing."""
    c = layout.cfg
    y0, y1 = layout.beds_y
    ys = np.arange(y0 + 0.25, y1 - 0.2, c.plant_spacing)
    out = []
    for i in range(layout.bed_count):
        e = layout.edges_at(ys)
        left, right = e[:, 2 * i], e[:, 2 * i + 1]
        for r in range(c.plant_rows):
            u = (r + 0.5) / c.plant_rows
            x = left + u * (right - left) + rng.normal(0, 0.02, len(ys))
            y = ys + rng.normal(0, 0.03, len(ys))
            keep = rng.random(len(ys)) >= c.missing_plant_rate
            out.append(np.stack([x[keep], y[keep]], axis=1))
    return np.concatenate(out) if out else np.zeros((0, 2))


def plant_mesh(layout: Layout, rng: np.random.Generator) -> Mesh:
    """All leaves of all plants as one mesh (4 triangles per leaf), on the level floor."""
    radius, leaves, green = STAGES[layout.cfg.growth_stage]
    radius = radius * layout.cfg.plant_spread
    centres = plant_positions(layout, rng)
    n = len(centres)
    if n == 0:
        return Mesh(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32), np.zeros(0, np.uint8),
                    np.zeros(0, np.uint8), np.zeros((0, 3), np.uint8))
    base_z = layout.ground_z_at(centres[:, 0], centres[:, 1]) + 0.015
    size = radius * rng.uniform(0.8, 1.15, n)
    k = np.arange(leaves)
    azimuth = k[None, :] * _GOLDEN + rng.uniform(0, 2 * np.pi, (n, 1)) + rng.normal(0, 0.15, (n, leaves))
    inner = (k / max(leaves - 1, 1))[None, :]  # later leaves are inner: shorter and more upright
    length = size[:, None] * (1.0 - 0.45 * inner) * rng.uniform(0.85, 1.05, (n, leaves))
    lift = np.radians(25 + 45 * inner + rng.normal(0, 5, (n, leaves)))
    droop = 0.35 * (1 - inner) * rng.uniform(0.6, 1.2, (n, leaves))
    # a leaf is a cupped diamond: base, three vertices across its widest part, tip (4 triangles)
    t = np.array([0.0, 0.55, 0.55, 0.55, 1.0])
    s = np.array([0.0, -1.0, 0.0, 1.0, 0.0])
    reach = length[..., None] * t * np.cos(lift)[..., None]
    height = length[..., None] * (t * np.sin(lift)[..., None] - droop[..., None] * t**2)
    across = 0.3 * length[..., None] * s
    ca, sa = np.cos(azimuth)[..., None], np.sin(azimuth)[..., None]
    vx = centres[:, 0, None, None] + reach * ca - across * sa
    vy = centres[:, 1, None, None] + reach * sa + across * ca
    vz = base_z[:, None, None] + height + 0.25 * np.abs(across)  # raised edges: a cupped leaf
    vertices = np.stack([vx, vy, vz], axis=-1).reshape(-1, 3)
    per_leaf = np.array([[0, 1, 2], [0, 2, 3], [1, 4, 2], [2, 4, 3]])
    faces = (np.arange(n * leaves)[:, None, None] * 5 + per_leaf[None]).reshape(-1, 3)
    shade = rng.uniform(0.85, 1.1, (n, 1)) * (1 + 0.25 * inner)  # hearts are lighter
    shade = shade * rng.uniform(0.92, 1.08, (n, leaves))
    colours = np.clip(np.asarray(green)[None, None, :] * shade[..., None], 0, 255).astype(np.uint8)
    colours = np.repeat(colours.reshape(-1, 3), len(per_leaf), axis=0)
    T = len(faces)
    return Mesh(vertices.astype(np.float32), faces.astype(np.uint32), np.full(T, PLANT, np.uint8),
                np.full(T, LEAF, np.uint8), colours)
