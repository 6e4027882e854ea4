"""Measuring the greenhouse from the semantic grid map (paper section 3.2) and scoring the map.

The map is expected in the aligned map frame of ``mapping.ground`` (beds along y, the paved path
at small y). The path band and the beds' side are those of ``core.layout.path_band``, the rule
the alignment and the planner use too. Measured from the map alone:

- the paved path width: path cells per column across the path band (columns where both edges
  are observed), trimmed mean;
- bed and furrow widths at 1, 3 and 5 m from the path's edge on the beds' side: runs of bed / furrow cells
  along x in the rows of a +-0.25 m band, bounded on both sides by the neighbouring class
  (furrow beside bed, bed beside furrow), grouped across rows by their centre;
- support poles: small background blobs enclosed by known ground; spacing between neighbouring
  poles of one row (x, between pole lines) and of one pole line (y).

With the scene description (scene.json of the twin) and the map-to-world transform, each
measurement is matched to the true bed, furrow or pole and MAE / MRE are reported as in the
paper's Table 5. ``map_accuracy`` compares the map cell by cell with the true raster.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from scipy import ndimage

from core.classes import IGNORE_LABEL, UNKNOWN
from core.gridmap import SemanticGridMap
from core.io import read_json
from core.layout import PathBand, path_band
from core.metrics import confusion_matrix, segmentation_metrics

DISTANCES = (1.0, 3.0, 5.0)


def _to_world(T_world_map: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = np.stack([x, y, np.zeros_like(x), np.ones_like(x)]) if np.ndim(x) else np.array([x, y, 0.0, 1.0])
    w = T_world_map @ p
    return w[0], w[1]


def _runs(row: np.ndarray) -> list[tuple[int, int, int]]:
    """``(start, end_exclusive, class)`` runs of equal values in a 1-D array."""
    change = np.flatnonzero(np.diff(row)) + 1
    starts = np.r_[0, change]
    ends = np.r_[change, len(row)]
    return [(int(s), int(e), int(row[s])) for s, e in zip(starts, ends)]


def measure_path_width(m: SemanticGridMap, band: PathBand, shares: np.ndarray | None = None) -> dict | None:
    """Path width from the columns where the band and a margin on both sides are observed
    (path cells per column, or the sum of their path shares)."""
    r0, r1 = band.iy0, band.iy1
    margin = max(2, int(round(0.2 / m.resolution)))
    lo, hi = max(r0 - margin, 0), min(r1 + margin, m.shape[0] - 1)
    if r0 - margin < 0 or r1 + margin >= m.shape[0]:
        return None
    block = m.classes[lo : hi + 1]
    complete = (
        (block != UNKNOWN).all(axis=0)
        & (block[0] != m.class_table.id("paved_path"))
        & (block[-1] != m.class_table.id("paved_path"))
    )
    if complete.sum() < 5:
        return None
    path = m.class_table.id("paved_path")
    if shares is None:
        widths = (block[:, complete] == path).sum(axis=0) * m.resolution
    else:
        widths = np.nansum(shares[path, lo : hi + 1][:, complete], axis=0) * m.resolution
    lo_q, hi_q = np.quantile(widths, [0.1, 0.9])
    trimmed = widths[(widths >= lo_q) & (widths <= hi_q)]
    return {"width": float(trimmed.mean()), "columns": int(complete.sum())}


def _run_width(m: SemanticGridMap, shares: np.ndarray | None, c: int, r: int, s: int, e: int) -> float:
    """Width of the run ``[s, e)`` of class ``c`` in row ``r``: whole cells, or, with per-cell class
    shares, the class's share summed over the run and one cell either side (sub-cell edges)."""
    if shares is None:
        return (e - s) * m.resolution
    part = shares[c, r, max(s - 1, 0) : min(e + 1, m.shape[1])]
    return float(np.nansum(part)) * m.resolution


def measure_strips(
    m: SemanticGridMap,
    band: PathBand,
    shares: np.ndarray | None = None,
    distances=DISTANCES,
    half_band: float = 0.25,
) -> list[dict]:
    """Widths of beds and furrows at each distance from the path's edge on the beds' side (map frame)."""
    bed, furrow = m.class_table.id("planting_bed"), m.class_table.id("furrow")
    neighbour = {bed: furrow, furrow: bed}
    edge_y = band.edge_y(m)
    out = []
    for d in distances:
        centre = edge_y + band.beds_towards_y * d
        y_lo, y_hi = centre - half_band, centre + half_band
        rows = [r for r in range(m.shape[0]) if y_lo <= m.origin[1] + (r + 0.5) * m.resolution < y_hi]
        found = []  # (class, centre x, width)
        for r in rows:
            runs = _runs(m.classes[r])
            for k in range(1, len(runs) - 1):
                s, e, c = runs[k]
                if c in neighbour and runs[k - 1][2] == neighbour[c] and runs[k + 1][2] == neighbour[c]:
                    found.append(
                        (c, m.origin[0] + (s + e) / 2 * m.resolution, _run_width(m, shares, c, r, s, e))
                    )
        for c in (bed, furrow):
            items = sorted((x, w) for cc, x, w in found if cc == c)
            for group in _group_by_centre(items, gap=0.15):
                if len(group) < max(2, len(rows) // 2):
                    continue
                xs, ws = np.array(group).T
                out.append(
                    {
                        "class": m.class_table.names[c],
                        "distance": d,
                        "x": float(np.mean(xs)),
                        "y": float(centre),
                        "width": float(np.mean(ws)),
                        "rows": len(group),
                    }
                )
    return out


def _group_by_centre(items: list[tuple[float, float]], gap: float) -> list[list[tuple[float, float]]]:
    groups: list[list[tuple[float, float]]] = []
    for x, w in items:
        if groups and x - groups[-1][-1][0] <= gap:
            groups[-1].append((x, w))
        else:
            groups.append([(x, w)])
    return groups


def detect_poles(m: SemanticGridMap, max_diameter: float = 0.25) -> np.ndarray:
    """Centres ``(N, 2)`` (map frame) of small background blobs enclosed by known ground."""
    background = m.classes == m.class_table.id("background")
    labels, n = ndimage.label(background, structure=np.ones((3, 3)))
    if n == 0:
        return np.zeros((0, 2))
    max_cells = (max_diameter / m.resolution) ** 2
    centres = []
    for k, sl in enumerate(ndimage.find_objects(labels), start=1):
        blob = labels[sl] == k
        if blob.sum() > max_cells or max(blob.shape) * m.resolution > max_diameter:
            continue
        y0, x0 = max(sl[0].start - 1, 0), max(sl[1].start - 1, 0)
        y1, x1 = min(sl[0].stop + 1, m.shape[0]), min(sl[1].stop + 1, m.shape[1])
        window = labels[y0:y1, x0:x1] == k
        ring = ndimage.binary_dilation(window, np.ones((3, 3))) & ~window
        around = m.classes[y0:y1, x0:x1][ring]
        if len(around) == 0 or (around == UNKNOWN).any() or (around == m.class_table.id("background")).any():
            continue
        iy, ix = np.nonzero(window)
        cx, cy = m.cell_to_world(iy + y0, ix + x0)
        centres.append((cx.mean(), cy.mean()))
    return np.asarray(centres).reshape(-1, 2)


def _spacing_along(poles: np.ndarray, axis: int, gap: float) -> list[float]:
    """Gaps between neighbouring poles along ``axis`` within each row of poles that share the
    other coordinate (within ``gap``): a lone blob (a stray obstacle) forms no pair."""
    other = 1 - axis
    order = sorted((float(p[other]), float(p[axis])) for p in poles)
    rows = _group_by_centre(order, gap=gap)
    return [float(d) for row in rows if len(row) >= 2 for d in np.diff(sorted(v for _, v in row))]


def pole_spacing(poles: np.ndarray, line_gap: float = 0.5) -> dict:
    """Mean spacing of the poles along x (between pole lines) and along y (along a line), from
    pairs of neighbouring poles in the same row or column of the pole grid."""
    out: dict = {"poles": int(len(poles))}
    for name, axis in (("spacing_x", 0), ("spacing_y", 1)):
        gaps = _spacing_along(poles, axis, line_gap)
        if gaps:
            out[name] = float(np.mean(gaps))
            out[f"{name}_pairs"] = len(gaps)
    return out


def _errors(pairs: list[tuple[float, float]]) -> dict:
    if not pairs:
        return {"count": 0}
    m, t = np.array(pairs).T
    return {
        "count": len(pairs),
        "mae": float(np.mean(np.abs(m - t))),
        "mre": float(np.mean(np.abs(m - t) / t)),
        "mean_deviation": float(np.mean((m - t) / t)),
    }


def _truth_strip(items: list[dict], x: float, distance: float) -> float | None:
    for item in items:
        if item["x_min"] <= x <= item["x_max"]:
            return float(item.get("width_at", {}).get(f"{distance:g}", item["width"]))
    return None


def measure_map(
    m: SemanticGridMap,
    scene: dict | None = None,
    T_world_map: np.ndarray | None = None,
    shares: np.ndarray | None = None,
) -> dict:
    """All section-3.2 measurements of a map, with errors against ``scene`` when given.

    ``shares`` ``(K, ny, nx)``: each cell's (weighted) fraction of points per class, saved beside
    the map as ``grid_map_shares.npy``; with it, widths are measured to a fraction of a cell.
    """
    band = path_band(m)
    result: dict = {"path_band_found": band is not None}
    if band is None:
        return result
    path = measure_path_width(m, band, shares)
    strips = measure_strips(m, band, shares)
    poles = detect_poles(m)
    result.update({"path": path, "strips": strips, "poles": pole_spacing(poles)})
    if scene is None or T_world_map is None:
        return result
    errors: dict = {"bed": [], "furrow": []}
    for s in strips:
        wx, _ = _to_world(T_world_map, s["x"], s["y"])
        truth = _truth_strip(
            scene["beds"] if s["class"] == "planting_bed" else scene["furrows"], float(wx), s["distance"]
        )
        s["world_x"], s["truth"] = float(wx), truth
        if truth is not None:
            errors["bed" if s["class"] == "planting_bed" else "furrow"].append((s["width"], truth))
    summary = {"bed_width": _errors(errors["bed"]), "furrow_width": _errors(errors["furrow"])}
    if path:
        summary["path_width"] = _errors([(path["width"], float(scene["path"]["width"]))])
    spacing = result["poles"]
    if "spacing_x" in spacing:
        summary["pole_spacing"] = _errors([(spacing["spacing_x"], float(scene["pole_spacing"]))])
    if "spacing_y" in spacing and "pole_spacing_y" in scene:
        summary["pole_spacing_y"] = _errors([(spacing["spacing_y"], float(scene["pole_spacing_y"]))])
    result["errors"] = summary
    return result


def map_accuracy(m: SemanticGridMap, truth: SemanticGridMap, T_world_map: np.ndarray) -> dict:
    """Cell accuracy and mIoU of the map's observed cells against the true raster.

    Each observed cell's centre is taken to the world frame and compared with the truth cell
    there; truth-unknown cells and cells outside the truth are left out.
    """
    iy, ix = np.nonzero(m.classes != UNKNOWN)
    x, y = m.cell_to_world(iy, ix)
    wx, wy = _to_world(T_world_map, x.astype(float), y.astype(float))
    ty, tx = truth.world_to_cell(wx, wy)
    inside = (ty >= 0) & (ty < truth.shape[0]) & (tx >= 0) & (tx < truth.shape[1])
    target = np.full(len(iy), IGNORE_LABEL, np.int64)
    t = truth.classes[ty[inside], tx[inside]].astype(np.int64)
    target[inside] = np.where(t == UNKNOWN, IGNORE_LABEL, t)
    cm = confusion_matrix(target, m.classes[iy, ix].astype(np.int64), len(m.class_table))
    metrics = segmentation_metrics(cm, m.class_table.names)
    metrics["observed_area_m2"] = float(len(iy) * m.resolution**2)
    metrics["compared_cells"] = int((target != IGNORE_LABEL).sum())
    return metrics


def truth_under_map(m: SemanticGridMap, truth: SemanticGridMap, T_world_map: np.ndarray) -> SemanticGridMap:
    """The true raster where the map ``m`` lies, in the truth's own (world) frame and cells: its
    cells whose centres fall inside ``m``'s rectangle carried into the world, the others unknown,
    cropped to them. A path planned on ``m`` is judged on it after ``T_world_map`` carries the
    path into the world. Not resampled onto ``m``'s grid: where that grid is turned against the
    truth's by a fraction of a degree (a map frame fitted to estimated poses), nearest-cell
    resampling moves a furrow's edge by a whole cell along the bed and drops or doubles a pole's
    cells, and the crop a path crushes there would be miscounted."""
    iy, ix = np.indices(truth.shape)
    x, y = truth.cell_to_world(iy.ravel(), ix.ravel())
    mx, my = _to_world(np.linalg.inv(T_world_map), x.astype(float), y.astype(float))
    x0, x1, y0, y1 = m.extent
    inside = ((mx >= x0) & (mx < x1) & (my >= y0) & (my < y1)).reshape(truth.shape)
    if not inside.any():
        raise ValueError("the map does not overlap its true raster: check the map-to-world transform")
    rows, cols = np.flatnonzero(inside.any(axis=1)), np.flatnonzero(inside.any(axis=0))
    r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    classes = np.where(inside, truth.classes, UNKNOWN)[r0:r1, c0:c1].astype(np.int8)
    origin = (truth.origin[0] + c0 * truth.resolution, truth.origin[1] + r0 * truth.resolution)
    return SemanticGridMap(classes, truth.resolution, origin, truth.class_table)


def map_from_world_points(T_world_map: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``(N, 2)`` world points carried into the map frame."""
    inv = np.linalg.inv(T_world_map)
    x, y = _to_world(inv, points[:, 0].astype(float), points[:, 1].astype(float))
    return np.stack([x, y], 1)


def world_from_built_map(out_dir: str | os.PathLike) -> np.ndarray:
    """``T_world_map`` of a map ``infer_rgbd.py`` wrote: its map frame carried into the world (the
    sequence's true frame) through the frame fit of its trajectory to the true one (identity for
    given poses). The true poses only place the truth, as in its own metrics."""
    out = Path(out_dir)
    metrics = read_json(out / "metrics.json")
    world_from_input = np.asarray(metrics.get("trajectory", {}).get("frame_alignment", np.eye(4)), float)
    map_from_input = np.asarray(read_json(out / "alignment.json")["map_from_input"], float)
    return world_from_input @ np.linalg.inv(map_from_input)


def built_map_sequence(out_dir: str | os.PathLike) -> Path | None:
    """The sequence folder a map ``infer_rgbd.py`` wrote was built from (its metadata names it)."""
    out = Path(out_dir)
    if not (out / "grid_map.yaml").is_file():
        return None
    sequence = (SemanticGridMap.load(out / "grid_map.yaml").metadata or {}).get("sequence")
    return Path(sequence) if sequence else None


def truth_under_built_map(out_dir: str | os.PathLike) -> tuple[SemanticGridMap, np.ndarray] | None:
    """The sequence's true raster under the map in ``out_dir`` (``truth_under_map``) and the map's
    ``T_world_map`` that carries a path planned on it onto that truth; None when the map does not
    name its sequence, or the sequence has no true raster."""
    out = Path(out_dir)
    sequence = built_map_sequence(out)
    if sequence is None or not (sequence / "gt_map.yaml").is_file():
        return None
    grid = SemanticGridMap.load(out / "grid_map.yaml")
    truth = SemanticGridMap.load(sequence / "gt_map.yaml")
    T_world_map = world_from_built_map(out)
    return truth_under_map(grid, truth, T_world_map), T_world_map
