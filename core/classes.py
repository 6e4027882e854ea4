"""The one definition of the semantic classes used by datasets, models, maps and planners.

Class ids follow docs/design.md ("Formats: classes"): 0 background, 1 planting bed, 2 furrow,
3 paved path; 255 is the ignore label in label images and -1 the unknown value in maps. Code
looks classes up by name (``GREENHOUSE.id("furrow")``), never by repeating numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

IGNORE_LABEL = 255
UNKNOWN = -1
# Colour of unknown cells in map pictures (not part of the authors' palette).
UNKNOWN_COLOUR = (128, 128, 128)


@dataclass(frozen=True)
class ClassTable:
    """Names and display colours of a label set; index in the tuple is the class id."""

    names: tuple[str, ...]
    palette: tuple[tuple[int, int, int], ...]

    def __post_init__(self) -> None:
        if len(self.names) != len(self.palette):
            raise ValueError(f"class table has {len(self.names)} names but {len(self.palette)} colours")
        if len(set(self.names)) != len(self.names):
            raise ValueError(f"class names must be unique, got {self.names}")

    def __len__(self) -> int:
        return len(self.names)

    def id(self, name: str) -> int:
        """Class id of ``name``; raises ``KeyError`` naming the known classes."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"unknown class {name!r}; this table has {list(self.names)}") from None

    def colorize(self, ids: np.ndarray) -> np.ndarray:
        """RGB uint8 picture of an id array; ignore (255) and unknown (<0) become grey."""
        lut = np.zeros((256, 3), np.uint8)
        lut[:] = UNKNOWN_COLOUR
        lut[: len(self)] = np.asarray(self.palette, np.uint8)
        ids = np.asarray(ids)
        safe = np.where((ids < 0) | (ids >= len(self)), 255, ids).astype(np.uint8)
        return lut[safe]

    def to_dict(self) -> dict:
        return {"names": list(self.names), "palette": [list(c) for c in self.palette]}

    @classmethod
    def from_dict(cls, data: dict) -> ClassTable:
        return cls(tuple(data["names"]), tuple(tuple(int(v) for v in c) for c in data["palette"]))


# The authors' palette (shared/data/paper_grid_maps/README.md).
GREENHOUSE = ClassTable(
    names=("background", "planting_bed", "furrow", "paved_path"),
    palette=((0, 0, 0), (0, 127, 0), (127, 0, 0), (127, 127, 0)),
)
