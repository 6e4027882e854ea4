"""Colour-coded label masks (one colour per class) -> label PNGs in the project layout.

    python -m datasets.colour_masks IMAGES MASKS OUT --classes TABLE.yaml
        [--image-suffix S] [--mask-suffix S] [--splits SPLITS.yaml] [--val-ratio 0.2]
        [--ratios 0.7 0.2 0.1] [--seed 0] [--ignore-colour R,G,B ...] [--strict]

Every image under IMAGES (``*.png|jpg|jpeg``, searched recursively) is paired with the mask of
the same stem under MASKS, in the same subfolder: ``IMAGES/sub/KEY{image-suffix}.jpg`` with
``MASKS/sub/KEY{mask-suffix}.png`` (also ``.bmp``, ``.tif``). A mask is an RGB or palette
picture (a palette PNG is read by its colours); each pixel's colour is looked up in the class
table's palette and becomes that class's id. Colours of ``--ignore-colour`` become 255
(ignore) silently; any other colour is reported per file with its pixel count and becomes 255
with a warning, or stops the conversion with ``--strict``.

The class table is a YAML file ``{names: [...], palette: [[r, g, b], ...]}`` (RGB), or any
YAML holding that under ``classes:`` (a ``conf/dataset/*.yaml``); without ``--classes`` it is
the greenhouse table (the authors' palette).

OUT receives ``images/NAME.<ext>`` (the source file, copied unchanged), ``labels/NAME.png``
(uint8 class ids), ``splits.csv``, ``classes.yaml`` (the table; ``train.py`` checks that
``dataset.classes`` matches it) and ``conversion.json`` (sources, options, pixel counts per
class, unknown colours per file). NAME is the key, with subfolders joined by ``__``. OUT is
built beside itself and swapped in when every file converted (``core.io.atomic_path``): a
failed conversion leaves no half data set and any previous one intact.

Splits: ``--splits`` names them, a YAML ``{train: [...], val: [...], test: [...]}`` of names
(a number ``2`` also matches the name ``002``); a name listed twice is kept in test before val
before train (warned), images it does not list are left out (warned), and without a ``val``
list ``--val-ratio`` of the train images become val. Without ``--splits`` the images are split
in about ``--ratios``. Either way images in one subfolder (one greenhouse / growth stage) stay
in one split, as the LabelMe converter does; images at the top level are independent.

Errors are one line naming the file: a missing mask, a mask whose size differs from its image,
an unreadable image or mask, a bad class table or split file.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import yaml
from tqdm import tqdm

from core.classes import GREENHOUSE, IGNORE_LABEL, ClassTable
from core.cli import ArgumentParser, one_line_errors
from core.io import atomic_path, write_json, write_text
from datasets.folder import SPLIT_COLUMNS, SPLIT_NAMES, SPLITS_FILE
from datasets.images import IMAGE_SUFFIXES, read_rgb
from datasets.labelme import assign_splits

MASK_SUFFIXES = (".png", ".bmp", ".tif", ".tiff")
CLASSES_FILE = "classes.yaml"
REPORT_FILE = "conversion.json"
# The order in which a name listed under two splits is kept (the test set stays untouched).
SPLIT_PRECEDENCE = ("test", "val", "train")


class ConversionError(ValueError):
    """A file cannot be converted; the message is one line naming it."""


# ------------------------------------------------------------------ class table
def parse_class_table(data: object, source: str | os.PathLike) -> ClassTable:
    """A ``ClassTable`` from ``{names, palette}`` (or ``{classes: {names, palette}}``), checked."""
    if isinstance(data, dict) and "classes" in data and "names" not in data:
        data = data["classes"]
    if not isinstance(data, dict) or "names" not in data or "palette" not in data:
        raise ConversionError(f"{source}: a class table needs 'names' and 'palette' (or 'classes: {{...}}')")
    names, palette = data["names"], data["palette"]
    if not isinstance(names, list) or not all(isinstance(n, str) and n for n in names) or len(names) < 2:
        raise ConversionError(f"{source}: 'names' must be a list of at least two class names, got {names!r}")
    if not isinstance(palette, list) or len(palette) != len(names):
        raise ConversionError(
            f"{source}: 'palette' needs one [r, g, b] per name ({len(names)}), got {palette!r}"
        )
    for name, colour in zip(names, palette):
        if not (
            isinstance(colour, list)
            and len(colour) == 3
            and all(isinstance(v, int) and 0 <= v <= 255 for v in colour)
        ):
            raise ConversionError(f"{source}: colour of {name!r} must be [r, g, b] in 0..255, got {colour!r}")
    seen: dict[tuple[int, ...], str] = {}
    for name, colour in zip(names, palette):
        if tuple(colour) in seen:
            raise ConversionError(f"{source}: {name!r} and {seen[tuple(colour)]!r} share the colour {colour}")
        seen[tuple(colour)] = name
    try:
        return ClassTable(tuple(names), tuple(tuple(c) for c in palette))
    except ValueError as err:
        raise ConversionError(f"{source}: {err}") from None


def read_class_table(path: str | os.PathLike) -> ClassTable:
    """The class table of a YAML file (see ``parse_class_table``); errors name the file."""
    path = Path(path)
    if not path.is_file():
        raise ConversionError(f"{path}: class table file not found")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ConversionError(f"{path}: not valid YAML ({' '.join(str(err).split())})") from None
    return parse_class_table(data, path)


def class_table_yaml(classes: ClassTable) -> str:
    """``classes.yaml`` text: the table in the form of ``dataset.classes``."""
    names = ", ".join(classes.names)
    palette = ", ".join(f"[{r}, {g}, {b}]" for r, g, b in classes.palette)
    return (
        f"# class id = position; palette is RGB. Train with dataset.classes set to this table.\n"
        f"names: [{names}]\npalette: [{palette}]\n"
    )


# ------------------------------------------------------------------ masks -> ids
def _codes(rgb: np.ndarray) -> np.ndarray:
    rgb = rgb.astype(np.uint32)
    return (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]


def _rgb(code: int) -> tuple[int, int, int]:
    return (code >> 16) & 255, (code >> 8) & 255, code & 255


def colours_to_ids(
    mask: np.ndarray, classes: ClassTable, ignore_colours: Sequence[Sequence[int]] = ()
) -> tuple[np.ndarray, dict[tuple[int, int, int], int]]:
    """uint8 class ids of an RGB mask ``(H, W, 3)`` and the unknown colours with their pixel counts.

    Palette colours become their class id, ``ignore_colours`` and unknown colours 255.
    """
    known = {int(c): i for i, c in enumerate(_codes(np.asarray(classes.palette, np.uint8)))}
    ignored = {int(c) for c in _codes(np.asarray(ignore_colours, np.uint8).reshape(-1, 3))}
    colours, inverse, counts = np.unique(_codes(mask).ravel(), return_inverse=True, return_counts=True)
    lut = np.full(len(colours), IGNORE_LABEL, np.uint8)
    unknown = {}
    for k, (code, count) in enumerate(zip(colours.tolist(), counts.tolist())):
        if code in known:
            lut[k] = known[code]
        elif code not in ignored:
            unknown[_rgb(code)] = count
    return lut[inverse].reshape(mask.shape[:2]), unknown


def describe_unknown(unknown: dict[tuple[int, int, int], int], limit: int = 6) -> str:
    """``(r, g, b) x N px`` for the most frequent unknown colours."""
    items = sorted(unknown.items(), key=lambda kv: -kv[1])
    text = ", ".join(f"{c} x {n} px" for c, n in items[:limit])
    return text + (f" and {len(items) - limit} more colours" if len(items) > limit else "")


# ------------------------------------------------------------------ pairing
def _strip(stem: str, suffix: str) -> str | None:
    if not suffix:
        return stem
    return stem[: -len(suffix)] if stem.endswith(suffix) and len(stem) > len(suffix) else None


def find_pairs(
    images: str | os.PathLike, masks: str | os.PathLike, image_suffix: str = "", mask_suffix: str = ""
) -> list[tuple[str, str, Path, Path]]:
    """``(name, group, image, mask)`` per image, sorted; ``ConversionError`` for a missing mask.

    ``group`` is the image's subfolder (one greenhouse / growth stage), or its own name at the top level.
    """
    images, masks = Path(images), Path(masks)
    for folder, what in ((images, "image"), (masks, "mask")):
        if not folder.is_dir():
            raise ConversionError(f"{folder}: {what} folder not found")
    found = sorted(p for p in images.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
    pairs, skipped, names = [], [], {}
    for image in found:
        rel = image.relative_to(images)
        key = _strip(image.stem, image_suffix)
        if key is None:
            skipped.append(rel.as_posix())
            continue
        candidates = [masks / rel.parent / f"{key}{mask_suffix}{s}" for s in MASK_SUFFIXES]
        mask = next((c for c in candidates if c.is_file()), None)
        if mask is None:
            raise ConversionError(f"{image}: no mask {candidates[0]} (nor {', '.join(MASK_SUFFIXES[1:])})")
        name = "__".join([*rel.parent.parts, key])
        if name in names:
            raise ConversionError(f"{image}: same name {name!r} as {names[name]} (two image formats?)")
        names[name] = image
        group = rel.parent.as_posix() if rel.parent.parts else name
        pairs.append((name, group, image, mask))
    if skipped:
        warnings.warn(
            f"{images}: {len(skipped)} images without the suffix {image_suffix!r} are left out "
            f"(e.g. {skipped[0]})",
            stacklevel=2,
        )
    if not pairs:
        raise ConversionError(
            f"{images}: no images (*{', *'.join(IMAGE_SUFFIXES)}) with the suffix {image_suffix!r}"
        )
    return pairs


# ------------------------------------------------------------------ splits
def _match_entry(entry: object, names: Sequence[str]) -> list[str]:
    if isinstance(entry, bool):
        return []
    if isinstance(entry, int):
        return [n for n in names if n.isdigit() and int(n) == entry]
    return [n for n in names if n == str(entry)]


def read_split_lists(
    path: str | os.PathLike, names: Sequence[str], groups: dict[str, str], val_ratio: float, seed: int
) -> dict[str, str]:
    """Name -> split from a YAML ``{train: [...], val: [...], test: [...]}`` (see the module doc)."""
    path = Path(path)
    if not path.is_file():
        raise ConversionError(f"{path}: split file not found")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ConversionError(f"{path}: not valid YAML ({' '.join(str(err).split())})") from None
    if not isinstance(data, dict) or not data or set(data) - set(SPLIT_NAMES):
        raise ConversionError(
            f"{path}: expected lists under {'/'.join(SPLIT_NAMES)}, got keys "
            f"{sorted(data) if isinstance(data, dict) else type(data).__name__}"
        )
    split_of: dict[str, str] = {}
    twice = []
    for split in reversed(SPLIT_PRECEDENCE):  # train first, overwritten by val, then by test
        entries = data.get(split) or []
        if not isinstance(entries, list):
            raise ConversionError(f"{path}: {split} must be a list of names, got {entries!r}")
        unmatched = []
        for entry in entries:
            matched = _match_entry(entry, names)
            if not matched:
                unmatched.append(entry)
            for name in matched:
                if name in split_of and split_of[name] != split:
                    twice.append(f"{name} ({split_of[name]} and {split})")
                split_of[name] = split
        if unmatched:
            raise ConversionError(
                f"{path}: {split} entries {unmatched[:5]} match no image "
                f"(names look like {names[0]!r}; check --image-suffix)"
            )
    if twice:
        warnings.warn(
            f"{path}: {', '.join(twice)} listed in two splits; kept in the later of "
            f"{' > '.join(SPLIT_PRECEDENCE)} only",
            stacklevel=2,
        )
    left_out = [n for n in names if n not in split_of]
    if left_out:
        warnings.warn(
            f"{path}: {len(left_out)} images are in no split and left out (e.g. {left_out[0]})", stacklevel=2
        )
    if "val" not in data and val_ratio > 0:
        train = [n for n in names if split_of.get(n) == "train"]
        moved = assign_splits([groups[n] for n in train], (1 - val_ratio, val_ratio, 0.0), seed)
        for name in train:
            split_of[name] = moved[groups[name]]
    return split_of


# ------------------------------------------------------------------ conversion
def _prepare_out(out: Path) -> None:
    """Refuse to replace a non-empty folder that is not a data set (no splits.csv)."""
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not (out / SPLITS_FILE).is_file())):
        raise ConversionError(
            f"{out}: exists and is not a data set folder (no {SPLITS_FILE}); "
            "give a new or empty output folder"
        )


def convert_folder(
    images: str | os.PathLike,
    masks: str | os.PathLike,
    out: str | os.PathLike,
    classes: ClassTable = GREENHOUSE,
    image_suffix: str = "",
    mask_suffix: str = "",
    splits: str | os.PathLike | None = None,
    val_ratio: float = 0.2,
    ratios: Sequence[float] = (0.7, 0.2, 0.1),
    seed: int = 0,
    ignore_colours: Sequence[Sequence[int]] = (),
    strict: bool = False,
    progress: bool = True,
) -> dict:
    """Convert every image/mask pair into the project layout under ``out``; returns the report."""
    out = Path(out)
    _prepare_out(out)
    pairs = find_pairs(images, masks, image_suffix, mask_suffix)
    names = [name for name, _, _, _ in pairs]
    groups = {name: group for name, group, _, _ in pairs}
    if splits is not None:
        split_of = read_split_lists(splits, names, groups, val_ratio, seed)
    else:
        by_group = assign_splits([groups[n] for n in names], ratios, seed)
        split_of = {n: by_group[groups[n]] for n in names}
    kept = [p for p in pairs if p[0] in split_of]
    pixels = np.zeros(len(classes), np.int64)
    ignored_px, unknown_of = 0, {}
    with atomic_path(out) as tmp:
        (tmp / "images").mkdir(parents=True)
        (tmp / "labels").mkdir()
        for name, _, image_path, mask_path in tqdm(
            kept, desc="colour masks", unit="img", disable=not progress
        ):
            image = read_rgb(image_path)  # checks that it decodes; the file itself is copied unchanged
            mask = read_rgb(mask_path)
            if mask.shape[:2] != image.shape[:2]:
                raise ConversionError(
                    f"{mask_path}: mask is {mask.shape[1]}x{mask.shape[0]} but its image "
                    f"{image_path} is {image.shape[1]}x{image.shape[0]} (W x H)"
                )
            label, unknown = colours_to_ids(mask, classes, ignore_colours)
            if unknown:
                message = f"{mask_path}: colours not in the class table: {describe_unknown(unknown)}"
                if strict:
                    raise ConversionError(message + " (--strict)")
                warnings.warn(message + f" -> {IGNORE_LABEL} (ignore)", stacklevel=2)
                unknown_of[name] = {",".join(map(str, c)): n for c, n in unknown.items()}
            pixels += np.bincount(label.ravel(), minlength=256)[: len(classes)]
            ignored_px += int((label == IGNORE_LABEL).sum())
            shutil.copyfile(image_path, tmp / "images" / f"{name}{image_path.suffix.lower()}")
            if not cv2.imwrite(str(tmp / "labels" / f"{name}.png"), label):
                raise ConversionError(f"{tmp / 'labels' / name}.png: cannot be written")
        rows = [",".join(SPLIT_COLUMNS)] + [f"{n},{split_of[n]},{groups[n]}," for n, _, _, _ in kept]
        write_text(tmp / SPLITS_FILE, "\n".join(rows) + "\n")
        write_text(tmp / CLASSES_FILE, class_table_yaml(classes))
        report = {
            "images": str(images),
            "masks": str(masks),
            "image_suffix": image_suffix,
            "mask_suffix": mask_suffix,
            "splits_file": None if splits is None else str(splits),
            "seed": seed,
            "strict": strict,
            "classes": classes.to_dict(),
            "ignore_colours": [list(c) for c in ignore_colours],
            "split_counts": {s: sum(split_of[n] == s for n, _, _, _ in kept) for s in SPLIT_NAMES},
            "left_out": [n for n in names if n not in split_of],
            "class_pixels": dict(zip(classes.names, pixels.tolist())),
            "ignored_pixels": ignored_px,
            "unknown_colours": unknown_of,
        }
        write_json(tmp / REPORT_FILE, report)
    return report


def _colour(text: str) -> tuple[int, int, int]:
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(0 <= v <= 255 for v in values):
        raise argparse.ArgumentTypeError(f"{text!r} is not R,G,B with values in 0..255")
    return values  # type: ignore[return-value]


def main(argv: Sequence[str] | None = None) -> None:
    parser = ArgumentParser(prog="python -m datasets.colour_masks", description=__doc__.split("\n\n")[0])
    parser.add_argument("images", help="folder of images (*.png|jpg|jpeg, searched recursively)")
    parser.add_argument("masks", help="folder of colour masks, same subfolders as the images")
    parser.add_argument("out", help="output folder (images/, labels/, splits.csv, classes.yaml)")
    parser.add_argument("--classes", help="class table YAML {names, palette} (default: the greenhouse table)")
    parser.add_argument("--image-suffix", default="", help="end of the image stems, cut off (e.g. _image)")
    parser.add_argument(
        "--mask-suffix", default="", help="end of the mask stems after the key (e.g. _annotation)"
    )
    parser.add_argument("--splits", help="YAML {train: [...], val: [...], test: [...]} of names or numbers")
    parser.add_argument(
        "--val-ratio",
        type=float,
        default=0.2,
        help="with --splits and no val list: share of the train images moved to val",
    )
    parser.add_argument(
        "--ratios",
        type=float,
        nargs=3,
        default=(0.7, 0.2, 0.1),
        metavar=("TRAIN", "VAL", "TEST"),
        help="without --splits: split shares",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--ignore-colour",
        type=_colour,
        action="append",
        default=[],
        metavar="R,G,B",
        help="a colour that means 'not labelled' (255), repeatable",
    )
    parser.add_argument("--strict", action="store_true", help="stop at a colour not in the table")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    if not 0 <= args.val_ratio < 1:
        parser.error(f"--val-ratio {args.val_ratio} must lie in [0, 1)")
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        warnings.showwarning = _one_line_warning
        with one_line_errors(parser.prog):
            classes = read_class_table(args.classes) if args.classes else GREENHOUSE
            report = convert_folder(
                args.images,
                args.masks,
                args.out,
                classes,
                args.image_suffix,
                args.mask_suffix,
                args.splits,
                args.val_ratio,
                args.ratios,
                args.seed,
                args.ignore_colour,
                args.strict,
                not args.no_progress,
            )
    counts = report["split_counts"]
    total = sum(report["class_pixels"].values()) or 1
    shares = ", ".join(f"{n} {v / total:.1%}" for n, v in report["class_pixels"].items())
    print(
        f"wrote {args.out}: {counts['train']} train, {counts['val']} val, {counts['test']} test images; "
        f"labelled pixels {shares}; {report['ignored_pixels']} pixels ignored; "
        f"{len(report['unknown_colours'])} files with unknown colours"
    )
    palette = ",".join(f"[{r},{g},{b}]" for r, g, b in classes.palette)
    print(
        f"train with: python train.py dataset=folder dataset.root={args.out} "
        f"'dataset.classes.names=[{','.join(classes.names)}]' 'dataset.classes.palette=[{palette}]' "
        f"hydra.run.dir=outputs/train/{Path(args.out).name}"
    )


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
    tqdm.write(f"warning: {message}", file=sys.stderr)


if __name__ == "__main__":
    main()
