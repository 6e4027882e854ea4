"""The semantic grid map: the file contract between mapping, the digital twin and planning.

In memory a map is an ``int8`` array ``classes[iy, ix]`` of class ids (``UNKNOWN`` = -1 for
never-observed cells). Cell ``(iy, ix)`` covers ``x in origin_x + [ix, ix + 1) * resolution``
and ``y in origin_y + [iy, iy + 1) * resolution``: row 0 is the smallest y.

On disk (docs/design.md, "Formats: semantic grid map") a map is three files with one stem:

- ``STEM.yaml``: a ROS ``map_server``-style header (``image``, ``resolution``,
  ``origin: [x, y, yaw]``) plus ``array``, ``unknown`` and the class table;
- ``STEM.png``: the map in the class palette, top row = largest y, as ``map_server`` draws it;
- ``STEM.npy``: the class-id array above (row 0 = smallest y).

The authors' CSV (``x,y,R,G,B`` per observed cell, see shared/data/paper_grid_maps) is read
and written too.
"""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml

from core.classes import GREENHOUSE, UNKNOWN, ClassTable
from core.io import atomic_path, write_text


@dataclass
class SemanticGridMap:
    """A 2-D semantic raster on the ground plane, in metres."""

    classes: np.ndarray
    resolution: float
    origin: tuple[float, float] = (0.0, 0.0)
    class_table: ClassTable = GREENHOUSE
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.classes = np.asarray(self.classes)
        if self.classes.ndim != 2:
            raise ValueError(f"grid map must be 2-D, got shape {self.classes.shape}")
        if not self.resolution > 0:
            raise ValueError(f"grid map resolution must be positive, got {self.resolution}")
        self.classes = self.classes.astype(np.int8, copy=False)
        bad = (self.classes != UNKNOWN) & ((self.classes < 0) | (self.classes >= len(self.class_table)))
        if bad.any():
            raise ValueError(f"grid map holds class ids outside 0..{len(self.class_table) - 1} and {UNKNOWN}")
        self.origin = (float(self.origin[0]), float(self.origin[1]))

    @property
    def shape(self) -> tuple[int, int]:
        return self.classes.shape

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """``(x_min, x_max, y_min, y_max)`` in metres."""
        ny, nx = self.shape
        x0, y0 = self.origin
        return x0, x0 + nx * self.resolution, y0, y0 + ny * self.resolution

    def world_to_cell(self, x: np.ndarray | float, y: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Cell indices ``(iy, ix)`` containing the points (may lie outside the map)."""
        ix = np.floor((np.asarray(x) - self.origin[0]) / self.resolution).astype(np.int64)
        iy = np.floor((np.asarray(y) - self.origin[1]) / self.resolution).astype(np.int64)
        return iy, ix

    def cell_to_world(self, iy: np.ndarray | int, ix: np.ndarray | int) -> tuple[np.ndarray, np.ndarray]:
        """Centre ``(x, y)`` of cells."""
        x = self.origin[0] + (np.asarray(ix) + 0.5) * self.resolution
        y = self.origin[1] + (np.asarray(iy) + 0.5) * self.resolution
        return x, y

    def mask(self, name: str) -> np.ndarray:
        """Boolean mask of the cells of the class called ``name``."""
        return self.classes == self.class_table.id(name)

    def to_rgb(self) -> np.ndarray:
        """Picture of the map, top row = largest y."""
        return self.class_table.colorize(self.classes)[::-1]

    # ------------------------------------------------------------------ files
    def save(self, path: str | os.PathLike) -> Path:
        """Write ``STEM.yaml``, ``STEM.png`` and ``STEM.npy``; returns the YAML path."""
        path = Path(path).with_suffix(".yaml")
        stem = path.with_suffix("")
        with atomic_path(stem.with_suffix(".npy")) as tmp:
            with open(tmp, "wb") as f:
                np.save(f, self.classes)
        with atomic_path(stem.with_suffix(".png")) as tmp:
            ok, buf = cv2.imencode(".png", cv2.cvtColor(self.to_rgb(), cv2.COLOR_RGB2BGR))
            tmp.write_bytes(buf.tobytes())
        header = {
            "image": stem.name + ".png",
            "array": stem.name + ".npy",
            "resolution": float(self.resolution),
            "origin": [self.origin[0], self.origin[1], 0.0],
            "unknown": UNKNOWN,
            **self.class_table.to_dict(),
        }
        if self.metadata:
            header["metadata"] = self.metadata
        write_text(path, yaml.safe_dump(header, sort_keys=False))
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> SemanticGridMap:
        """Read a map from its YAML header (or the authors' CSV, by extension)."""
        path = Path(path)
        if path.suffix.lower() == ".csv":
            return read_authors_csv(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: grid map header not found")
        try:
            header = yaml.safe_load(path.read_text())
            resolution = float(header["resolution"])
            origin = header.get("origin", [0.0, 0.0, 0.0])
        except (yaml.YAMLError, KeyError, TypeError, ValueError) as err:
            raise ValueError(f"{path}: not a grid map header ({err})") from None
        if len(origin) > 2 and abs(float(origin[2])) > 1e-9:
            raise ValueError(f"{path}: rotated map origins (yaw {origin[2]}) are not supported")
        table = ClassTable.from_dict(header) if "names" in header else GREENHOUSE
        array_file = path.parent / header.get("array", path.with_suffix(".npy").name)
        if array_file.is_file():
            classes = np.load(array_file, allow_pickle=False)
        elif "image" in header:
            classes = _classes_from_png(path.parent / header["image"], table)
        else:
            raise FileNotFoundError(f"{path}: neither the class array {array_file.name} nor an 'image' entry")
        try:
            return cls(classes, resolution, (origin[0], origin[1]), table, header.get("metadata", {}))
        except ValueError as err:
            raise ValueError(f"{path}: {err}") from None

    def save_csv(self, path: str | os.PathLike) -> None:
        """Write the authors' CSV: one row per observed cell, classes as palette colours."""
        iy, ix = np.nonzero(self.classes != UNKNOWN)
        x, y = self.cell_to_world(iy, ix)
        colours = np.asarray(self.class_table.palette)[self.classes[iy, ix]]
        lines = ["x,y,R,G,B"]
        lines += [f"{a:.6g},{b:.6g},{c[0]},{c[1]},{c[2]}" for a, b, c in zip(x, y, colours)]
        write_text(path, "\n".join(lines) + "\n")


def _classes_from_png(path: Path, table: ClassTable) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise FileNotFoundError(f"{path}: grid map image missing or unreadable")
    rgb = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)[::-1]
    classes = np.full(rgb.shape[:2], UNKNOWN, np.int8)
    for cid, colour in enumerate(table.palette):
        classes[np.all(rgb == colour, axis=-1)] = cid
    return classes


def _smallest_step(centres: np.ndarray) -> float:
    """Smallest gap between distinct cell centres along one axis (inf if only one)."""
    steps = np.diff(np.unique(np.round(centres, 6)))
    steps = steps[steps > 1e-6]
    return float(steps.min()) if steps.size else float("inf")


def read_authors_csv(path: str | os.PathLike, table: ClassTable = GREENHOUSE) -> SemanticGridMap:
    """Read the authors' ``x,y,R,G,B`` CSV; the resolution is inferred from the cell centres.

    Rows may be in any order; cells without a row are unknown. A colour outside the palette
    raises an error naming the file and the line.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: CSV grid map not found")
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = [h.strip() for h in next(reader, [])]
        if header[:5] != ["x", "y", "R", "G", "B"]:
            raise ValueError(f"{path}: expected header x,y,R,G,B, got {','.join(header)}")
        rows, line_nos = [], []
        for line_no, row in enumerate(reader, start=2):
            if not row:
                continue
            line_nos.append(line_no)
            if len(row) < 5:
                raise ValueError(f"{path}:{line_no}: expected 5 fields x,y,R,G,B, got {len(row)}")
            try:
                rows.append([float(v) for v in row[:5]])
            except ValueError:
                raise ValueError(f"{path}:{line_no}: not a number in {row}") from None
    if not rows:
        raise ValueError(f"{path}: no cells")
    data = np.asarray(rows)
    res = min(_smallest_step(data[:, 0]), _smallest_step(data[:, 1]))
    if not np.isfinite(res):
        raise ValueError(f"{path}: cannot infer the cell size from a single cell")
    x0 = data[:, 0].min() - res / 2
    y0 = data[:, 1].min() - res / 2
    ix = np.rint((data[:, 0] - x0) / res - 0.5).astype(np.int64)
    iy = np.rint((data[:, 1] - y0) / res - 0.5).astype(np.int64)
    lut = {tuple(c): i for i, c in enumerate(table.palette)}
    colours = data[:, 2:5].astype(np.int64).tolist()  # plain ints, so that messages read (1, 2, 3)
    ids = np.empty(len(data), np.int8)
    for k, c in enumerate(map(tuple, colours)):
        if c not in lut:
            palette = ", ".join(f"{n} {tuple(p)}" for n, p in zip(table.names, table.palette))
            raise ValueError(f"{path}:{line_nos[k]}: colour {c} is not in the palette ({palette})")
        ids[k] = lut[c]
    classes = np.full((iy.max() + 1, ix.max() + 1), UNKNOWN, np.int8)
    classes[iy, ix] = ids
    return SemanticGridMap(classes, res, (round(x0, 9), round(y0, 9)), table)
