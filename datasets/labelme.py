"""LabelMe JSON (the paper's annotation tool) -> label PNGs in the project layout.

    python -m datasets.labelme SRC_DIR OUT_DIR [--ratios 0.7 0.2 0.1] [--seed 0]

Every ``*.json`` under SRC_DIR becomes ``OUT_DIR/images/NAME.png`` (from ``imagePath`` beside
the JSON, or the embedded ``imageData``) and ``OUT_DIR/labels/NAME.png`` (uint8 class ids).
Shapes are filled in file order, later ones on top (as LabelMe draws them); pixels no shape
covers become ``background`` (or 255 with ``--unlabelled ignore``). Shape labels are matched
to class names case-insensitively, with the paper's terms as aliases (planting surface ->
planting_bed, ridge / ditch -> furrow, concrete path / pathway -> paved_path).
``splits.csv`` groups images by their folder under SRC_DIR (one folder per greenhouse and
growth stage) and puts each group wholly in train, val or test in about the given ratios.
"""

from __future__ import annotations

import base64
import json
import os
import random
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path

import cv2
import numpy as np

from core.classes import GREENHOUSE, IGNORE_LABEL, ClassTable
from core.cli import ArgumentParser, one_line_errors
from datasets.folder import SPLIT_COLUMNS, SPLIT_NAMES
from datasets.images import read_rgb

ALIASES = {
    "planting_surface": "planting_bed",
    "bed": "planting_bed",
    "cultivated_land": "planting_bed",
    "ridge": "furrow",
    "ditch": "furrow",
    "path": "paved_path",
    "pathway": "paved_path",
    "concrete_path": "paved_path",
    "road": "paved_path",
    "others": "background",
}
AREA_LESS = ("line", "linestrip", "point")


def _key(name: str) -> str:
    return name.strip().lower().replace(" ", "_").replace("-", "_")


def class_of(label: str, classes: ClassTable, aliases: dict[str, str], source: Path) -> int:
    """Class id of a LabelMe shape label; ``ValueError`` naming the file for an unknown label."""
    key = _key(label)
    names = {_key(n): i for i, n in enumerate(classes.names)}
    if key in names:
        return names[key]
    if key in aliases and _key(aliases[key]) in names:
        return names[_key(aliases[key])]
    raise ValueError(
        f"{source}: shape label {label!r} matches no class of {list(classes.names)} "
        f"nor an alias {sorted(aliases)}"
    )


def rasterize(
    annotation: dict,
    classes: ClassTable,
    source: Path,
    unlabelled: int = 0,
    aliases: dict[str, str] | None = None,
) -> np.ndarray:
    """The label image of one LabelMe annotation (``imageHeight`` x ``imageWidth``)."""
    aliases = ALIASES if aliases is None else aliases
    try:
        h, w = int(annotation["imageHeight"]), int(annotation["imageWidth"])
        shapes = annotation["shapes"]
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{source}: not a LabelMe annotation (missing {err})") from None
    label = np.full((h, w), unlabelled, np.uint8)
    for n, shape in enumerate(shapes):
        kind = shape.get("shape_type") or "polygon"
        cid = class_of(shape["label"], classes, aliases, source)
        points = np.asarray(shape["points"], np.float64)
        if kind == "polygon" and len(points) >= 3:
            cv2.fillPoly(label, [np.round(points).astype(np.int32)], cid)
        elif kind == "rectangle" and len(points) == 2:
            (x0, y0), (x1, y1) = np.round(points).astype(int)
            cv2.rectangle(label, (x0, y0), (x1, y1), cid, thickness=-1)
        elif kind == "circle" and len(points) == 2:
            centre = np.round(points[0]).astype(int)
            radius = int(round(float(np.linalg.norm(points[1] - points[0]))))
            cv2.circle(label, (int(centre[0]), int(centre[1])), radius, cid, thickness=-1)
        elif kind in AREA_LESS:
            warnings.warn(f"{source}: shape {n} ({kind}) has no area and is skipped", stacklevel=2)
        else:
            raise ValueError(
                f"{source}: shape {n} of type {kind!r} with {len(points)} points is not supported"
            )
    return label


def _image_of(annotation: dict, source: Path) -> np.ndarray:
    """The annotated picture: the file ``imagePath`` beside the JSON, else ``imageData``."""
    path = annotation.get("imagePath")
    if path and (source.parent / path).is_file():
        return read_rgb(source.parent / path)
    data = annotation.get("imageData")
    if not data:
        raise FileNotFoundError(f"{source}: image {path!r} not found and no embedded imageData")
    bgr = cv2.imdecode(np.frombuffer(base64.b64decode(data), np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"{source}: the embedded imageData cannot be decoded")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def assign_splits(groups: Sequence[str], ratios: Sequence[float], seed: int = 0) -> dict[str, str]:
    """Group -> split, whole groups only, filling each split towards its share of the images."""
    sizes: dict[str, int] = {}
    for g in groups:
        sizes[g] = sizes.get(g, 0) + 1
    order = sorted(sizes)
    random.Random(seed).shuffle(order)
    total, shares = len(groups), np.asarray(ratios, np.float64) / sum(ratios)
    filled = np.zeros(len(SPLIT_NAMES))
    split_of = {}
    for g in order:
        k = int(np.argmax(shares * total - filled))
        split_of[g] = SPLIT_NAMES[k]
        filled[k] += sizes[g]
    return split_of


def convert_folder(
    src: str | os.PathLike,
    out: str | os.PathLike,
    classes: ClassTable = GREENHOUSE,
    ratios: Sequence[float] = (0.7, 0.2, 0.1),
    seed: int = 0,
    unlabelled: int = 0,
) -> Path:
    """Convert every LabelMe JSON under ``src`` into the project layout under ``out``. Every
    annotation is read and checked before anything is written: a bad one leaves ``out`` as it was."""
    src, out = Path(src), Path(out)
    sources = sorted(src.rglob("*.json"))
    if not sources:
        raise FileNotFoundError(f"{src}: no LabelMe *.json files")
    for _ in _converted(src, sources, classes, unlabelled):  # the check: decoded, then dropped
        pass
    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "labels").mkdir(exist_ok=True)
    names, groups = [], []
    for name, group, image, label in _converted(src, sources, classes, unlabelled):
        cv2.imwrite(str(out / "images" / f"{name}.png"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(out / "labels" / f"{name}.png"), label)
        names.append(name)
        groups.append(group)
    split_of = assign_splits(groups, ratios, seed)
    rows = [",".join(SPLIT_COLUMNS)] + [f"{n},{split_of[g]},{g}," for n, g in zip(names, groups)]
    (out / "splits.csv").write_text("\n".join(rows) + "\n")
    return out


def _converted(
    src: Path, sources: Sequence[Path], classes: ClassTable, unlabelled: int
) -> Iterator[tuple[str, str, np.ndarray, np.ndarray]]:
    """Each annotation's output name, group (its folder), RGB image and label image."""
    for source in sources:
        try:
            annotation = json.loads(source.read_text())
        except json.JSONDecodeError as err:
            raise ValueError(f"{source}: not valid JSON ({err})") from None
        label = rasterize(annotation, classes, source, unlabelled)
        image = _image_of(annotation, source)
        if image.shape[:2] != label.shape:
            raise ValueError(f"{source}: image is {image.shape[:2]} but the annotation says {label.shape}")
        rel = source.relative_to(src)
        group = rel.parent.as_posix() if rel.parent.parts else "unknown"
        yield "__".join(rel.with_suffix("").parts), group, image, label


def main(argv: Sequence[str] | None = None) -> None:
    parser = ArgumentParser(prog="python -m datasets.labelme", description=__doc__.split("\n\n")[0])
    parser.add_argument("src", help="folder with LabelMe *.json (searched recursively)")
    parser.add_argument("out", help="output folder (images/, labels/, splits.csv)")
    parser.add_argument(
        "--ratios", type=float, nargs=3, default=(0.7, 0.2, 0.1), metavar=("TRAIN", "VAL", "TEST")
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--unlabelled", choices=("background", "ignore"), default="background")
    args = parser.parse_args(argv)
    unlabelled = GREENHOUSE.id("background") if args.unlabelled == "background" else IGNORE_LABEL
    with one_line_errors(parser.prog):
        out = convert_folder(args.src, args.out, ratios=args.ratios, seed=args.seed, unlabelled=unlabelled)
    print(f"wrote {out}/images, {out}/labels and {out}/splits.csv")


if __name__ == "__main__":
    main()
