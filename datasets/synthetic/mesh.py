"""Triangle meshes of the greenhouse with per-triangle class, material and colour.

Everything the renderer needs to know about a surface is attached to its triangles, so a
ray's label comes from the geometry it hits. Plants carry ``PLANT`` instead of a class: their
pixels take the class of the ground under the hit point (see ``render``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from datasets.synthetic.layout import BACKGROUND, BED, FURROW, PATH, Layout

#: Pseudo-class of plant triangles, resolved per pixel to the ground class below.
PLANT = 254

# Materials: shading behaviour (texture contrast, wetness, depth holes) per triangle.
SKY, SOIL_TOP, SOIL_LOW, CONCRETE, KERB, WALL, STEEL, LEAF = range(8)
MATERIALS = ("sky", "soil_top", "soil_low", "concrete", "kerb", "wall", "steel", "leaf")


@dataclass
class Mesh:
    """Triangles with per-triangle attributes (all arrays share the first axis of ``faces``)."""

    vertices: np.ndarray  # (V, 3) float32
    faces: np.ndarray  # (T, 3) uint32
    labels: np.ndarray  # (T,) uint8 class id or PLANT
    materials: np.ndarray  # (T,) uint8
    colours: np.ndarray  # (T, 3) uint8 base albedo

    @staticmethod
    def concat(parts: list[Mesh]) -> Mesh:
        offsets = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
        return Mesh(
            np.concatenate([p.vertices for p in parts]).astype(np.float32),
            np.concatenate([p.faces + o for p, o in zip(parts, offsets)]).astype(np.uint32),
            np.concatenate([p.labels for p in parts]),
            np.concatenate([p.materials for p in parts]),
            np.concatenate([p.colours for p in parts]),
        )


def _uniform(faces: np.ndarray, vertices: np.ndarray, label: int, material: int,
             colour: tuple[int, int, int]) -> Mesh:
    n = len(faces)
    return Mesh(vertices.astype(np.float32), faces.astype(np.uint32), np.full(n, label, np.uint8),
                np.full(n, material, np.uint8), np.tile(np.asarray(colour, np.uint8), (n, 1)))


def grid_faces(rows: int, cols: int) -> np.ndarray:
    """Two upward-facing triangles per quad of a ``rows x cols`` vertex grid (row-major)."""
    a = (np.arange(rows - 1)[:, None] * cols + np.arange(cols - 1)[None, :]).ravel()
    return np.concatenate([np.stack([a, a + 1, a + cols], 1), np.stack([a + 1, a + cols + 1, a + cols], 1)])


def box(lo: tuple[float, float, float], hi: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and outward-facing triangles of an axis-aligned box."""
    x = np.array([lo[0], hi[0]])
    y = np.array([lo[1], hi[1]])
    z = np.array([lo[2], hi[2]])
    v = np.array([[x[i & 1], y[(i >> 1) & 1], z[i >> 2]] for i in range(8)])
    f = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                  [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]])
    return v, f


def ground_mesh(layout: Layout, rng: np.random.Generator, soil: tuple[int, int, int]) -> Mesh:
    """Beds and furrows as one height field whose columns follow the bed edges row by row.

    Each bed contributes the slope foot, the slope middle (the class boundary, where the
    layout's edges lie), the top edge and interior top vertices on each side, so the
    triangles between two edge columns are exactly one class.
    """
    cfg = layout.cfg
    rows = len(layout.rows_y)
    half = cfg.slope_width / 2
    x0, x1 = layout.inner_x
    top_u = np.linspace(0.0, 1.0, 6)
    crown = 0.02 * (1 - (2 * top_u - 1) ** 2)
    cols_x, cols_z, seg_cls, seg_mat = [], [], [], []

    def add(x: np.ndarray, z: np.ndarray, cls: int | None = None, mat: int | None = None) -> None:
        if cols_x:  # the segment from the previous column to this one
            seg_cls.append(cls)
            seg_mat.append(mat)
        cols_x.append(x)
        cols_z.append(z)

    fz = layout.furrow_z
    for i in range(layout.bed_count + 1):
        lo = np.full(rows, x0) if i == 0 else layout.edges[:, 2 * i - 1] + half
        hi = np.full(rows, x1) if i == layout.bed_count else layout.edges[:, 2 * i] - half
        if i == 0:
            add(lo, fz[:, 0])
        add((lo + hi) / 2, fz[:, i], FURROW, SOIL_LOW)
        add(hi, fz[:, i], FURROW, SOIL_LOW)
        if i == layout.bed_count:
            break
        left, right, top = layout.edges[:, 2 * i], layout.edges[:, 2 * i + 1], layout.bed_z[:, i]
        add(left, (fz[:, i] + top) / 2, FURROW, SOIL_LOW)
        for u, c in zip(top_u, crown):
            add(left + half + u * (right - left - 2 * half), top + c, BED, SOIL_TOP)
        add(right, (fz[:, i + 1] + top) / 2, BED, SOIL_TOP)
        add(right + half, fz[:, i + 1], FURROW, SOIL_LOW)
    X = np.stack(cols_x, axis=1)
    Z = np.stack(cols_z, axis=1)
    Z = Z + rng.normal(0, 0.004, Z.shape)  # clods
    Z[0] = 0.0  # the first row sits on the path level: the step onto or down from the path
    Y = np.broadcast_to(layout.rows_y[:, None], X.shape)
    vertices = np.stack([X, Y, Z], axis=-1).reshape(-1, 3)
    cols = X.shape[1]
    faces = grid_faces(rows, cols)
    seg = np.tile(np.arange(cols - 1), rows - 1)
    seg = np.concatenate([seg, seg])  # both triangles of a quad share its segment
    labels = np.asarray(seg_cls, np.uint8)[seg]
    materials = np.asarray(seg_mat, np.uint8)[seg]
    colours = np.tile(np.asarray(soil, np.uint8), (len(faces), 1))
    return Mesh(vertices.astype(np.float32), faces.astype(np.uint32), labels, materials, colours)


def on_floor(mesh: Mesh, layout: Layout) -> Mesh:
    """``mesh`` on the layout's floor plane: every vertex raised by ``layout.floor_z`` at its y.

    A shear along z, so vertical edges (walls, poles) stay vertical and x, y are kept: the
    top-down truth is the same on a sloped floor. A level floor returns ``mesh`` itself.
    """
    if layout.cfg.floor_slope_deg == 0 or len(mesh.vertices) == 0:
        return mesh
    vertices = mesh.vertices.astype(np.float64)
    vertices[:, 2] += layout.floor_z(vertices[:, 1])
    return Mesh(vertices.astype(np.float32), mesh.faces, mesh.labels, mesh.materials, mesh.colours)


#: nominal base colours; each greenhouse tints them (soils and concrete differ between halls)
BASE_COLOURS = {SOIL_TOP: (112, 92, 74), CONCRETE: (150, 148, 142), KERB: (120, 118, 112),
                WALL: (196, 202, 198), STEEL: (150, 155, 160)}


def greenhouse_palette(rng: np.random.Generator) -> dict[int, tuple[int, int, int]]:
    """Base colours of one greenhouse: brightness +/-15 % and a slight hue shift per material.

    Bed and furrow soil share the one soil colour, so colour never tells them apart.
    """
    palette = {}
    for material, rgb in BASE_COLOURS.items():
        tint = rng.uniform(0.85, 1.15) * rng.uniform(0.94, 1.06, 3)
        palette[material] = tuple(int(v) for v in np.clip(np.asarray(rgb) * tint, 0, 255))
    return palette


def structure_mesh(layout: Layout, palette: dict[int, tuple[int, int, int]]) -> Mesh:
    """Paved path, kerb, walls (with door gaps at both path ends) and the steel poles."""
    c = layout.cfg
    W, L, wt = c.hall_width, c.hall_length, c.wall_thickness
    y0, y1 = layout.path_y0, layout.path_y1
    parts = []
    xs = np.linspace(0, W, int(np.ceil(W / 2.0)) + 1)
    pv = np.array([[x, y, 0.0] for y in (y0, y1) for x in xs])
    parts.append(_uniform(grid_faces(2, len(xs)), pv, PATH, CONCRETE, palette[CONCRETE]))
    v, f = box((wt, wt, -0.5), (W - wt, y0, 0.08))
    parts.append(_uniform(f, v, BACKGROUND, KERB, palette[KERB]))
    walls = [((0, 0), (W, wt)), ((0, L - wt), (W, L)),
             ((0, wt), (wt, y0)), ((0, y1), (wt, L - wt)),
             ((W - wt, wt), (W, y0)), ((W - wt, y1), (W, L - wt))]
    for (ax, ay), (bx, by) in walls:
        v, f = box((ax, ay, -0.5), (bx, by, c.wall_height))
        parts.append(_uniform(f, v, BACKGROUND, WALL, palette[WALL]))
    if len(layout.poles):
        parts.append(_uniform(*_poles(layout.poles, c.pole_radius, c.pole_height), BACKGROUND, STEEL,
                              palette[STEEL]))
    return Mesh.concat(parts)


def _poles(centres: np.ndarray, radius: float, height: float,
           sides: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Faces and vertices of prisms standing at ``centres``, corners on the nominal radius.

    Every surface point then lies within the radius, inside the raster's pole cells.
    """
    a = 2 * np.pi * (np.arange(sides) + 0.5) / sides
    ring = np.stack([radius * np.cos(a), radius * np.sin(a)], axis=1)
    k = np.arange(sides)
    side = np.concatenate([np.stack([k, (k + 1) % sides, k + sides], 1),
                           np.stack([(k + 1) % sides, (k + 1) % sides + sides, k + sides], 1)])
    verts, faces = [], []
    for n, (px, py) in enumerate(centres):
        bottom = np.column_stack([ring + (px, py), np.full(sides, -0.5)])
        top = np.column_stack([ring + (px, py), np.full(sides, height)])
        verts.append(np.concatenate([bottom, top]))
        faces.append(side + n * 2 * sides)
    return np.concatenate(faces), np.concatenate(verts)
