"""DBoW2 vocabularies for ORB-SLAM3: build one from images or RGB-D sequences, find one at run time.

ORB-SLAM3 needs a bag-of-words vocabulary of ORB descriptors; its official ``ORBvoc.txt`` is
not in the ``pyorbslam3`` wheel and is not downloaded here. ``python -m mapping.vocabulary``
builds one in DBoW2's text format, which ORB-SLAM3's text loader reads:

- line 1: ``k L scoring weighting`` (scoring 0 = L1 norm, weighting 0 = TF-IDF);
- then one line per node except the root, parents before children:
  ``parent is_leaf d0 .. d31 weight`` (the 32 descriptor bytes in decimal); the loader reads
  lines until the end of the file, so the file ends without a newline (an empty last line would
  become a bogus node).

The tree is DBoW2's hierarchical k-medians: each node's descriptors are split into ``k``
clusters (k-means++ seeds, Hamming distance, centres by the majority of each bit), down to
``L`` levels; a node with at most ``k`` descriptors gets one leaf per descriptor. Leaves are the
words, weighted by a smoothed inverse document frequency ``ln((N + 1) / n_i)`` over the ``N``
training images (``n_i`` of them contain word i). DBoW2's own ``ln(N / n_i)`` is 0 for a word
found in every image, and ORB-SLAM3 leaves features of zero-weight words out of its BoW
matching, which small training sets make common.

``find_vocabulary`` looks for the file to use: the configured path, then ``$PYORBSLAM3_VOCAB``,
then pyorbslam3's cache (``$PYORBSLAM3_CACHE``, else ``$XDG_CACHE_HOME/pyorbslam3``, else
``~/.cache/pyorbslam3``, file ``ORBvoc.txt``).
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numba import njit
from tqdm import tqdm

from core.cli import ArgumentParser, one_line_errors
from core.io import atomic_path

log = logging.getLogger(__name__)

DESCRIPTOR_BYTES = 32  # ORB: 256 bits
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm")
VOCAB_ENV = "PYORBSLAM3_VOCAB"
BUILD_COMMAND = "python -m mapping.vocabulary IMAGES_OR_SEQUENCES... OUT.txt"

# Popcount of every byte value: Hamming distance = sum of POPCOUNT[a ^ b] over the 32 bytes.
POPCOUNT = np.array([bin(i).count("1") for i in range(256)], np.int32)


# --------------------------------------------------------------------------- k-medians
@njit(cache=True, nogil=True)
def _assign(desc, centres, nc, labels, popcount):
    """Nearest centre (lowest index on ties) of every descriptor; returns how many changed."""
    changed = 0
    for i in range(desc.shape[0]):
        best, best_d = 0, 1 << 30
        for c in range(nc):
            d = 0
            for j in range(desc.shape[1]):
                d += popcount[desc[i, j] ^ centres[c, j]]
            if d < best_d:
                best, best_d = c, d
        if labels[i] != best:
            labels[i] = best
            changed += 1
    return changed


@njit(cache=True, nogil=True)
def kmedians(desc, k, uniform, max_iter, popcount):
    """Cluster ``desc`` ``(n, B)`` uint8 into at most ``k`` groups on Hamming distance.

    k-means++ seeds drawn with the numbers in ``uniform`` (``k`` values in [0, 1)), then
    assignment / majority-bit centre steps until no label changes (or ``max_iter``).
    Returns ``(labels (n,), centres (nc, B), nc)``; fewer than ``k`` centres when the
    descriptors have fewer distinct values. Some clusters may end empty (the caller drops them).
    """
    n, nb = desc.shape
    centres = np.zeros((k, nb), np.uint8)
    first = min(int(uniform[0] * n), n - 1)
    centres[0] = desc[first]
    nc = 1
    min_d2 = np.empty(n, np.float64)
    for i in range(n):
        d = 0
        for j in range(nb):
            d += popcount[desc[i, j] ^ centres[0, j]]
        min_d2[i] = d * d
    while nc < k:
        total = min_d2.sum()
        if total <= 0:
            break  # every descriptor equals a centre already
        cut = uniform[nc] * total
        pick, acc = n - 1, 0.0
        for i in range(n):
            acc += min_d2[i]
            if acc > cut and min_d2[i] > 0:
                pick = i
                break
        centres[nc] = desc[pick]
        for i in range(n):
            d = 0
            for j in range(nb):
                d += popcount[desc[i, j] ^ centres[nc, j]]
            if d * d < min_d2[i]:
                min_d2[i] = d * d
        nc += 1
    labels = np.full(n, -1, np.int64)
    counts = np.zeros((nc, nb * 8), np.int32)
    sizes = np.zeros(nc, np.int64)
    for _ in range(max_iter):
        if _assign(desc, centres, nc, labels, popcount) == 0:
            break
        counts[:] = 0
        sizes[:] = 0
        for i in range(n):
            c = labels[i]
            sizes[c] += 1
            for j in range(nb):
                v = desc[i, j]
                for b in range(8):
                    counts[c, j * 8 + b] += (v >> b) & 1
        for c in range(nc):
            if sizes[c] == 0:
                continue  # empty: keep the old centre
            half = (sizes[c] + 1) // 2  # DBoW2: a bit is set when at least half the members have it
            for j in range(nb):
                v = 0
                for b in range(8):
                    if counts[c, j * 8 + b] >= half:
                        v |= 1 << b
                centres[c, j] = v
    return labels, centres[:nc].copy(), nc


# --------------------------------------------------------------------------- the tree
@dataclass
class Vocabulary:
    """A DBoW2 tree without its root: node ``i`` of the arrays is node id ``i + 1`` of the file."""

    k: int
    levels: int
    parents: np.ndarray  # (M,) int64, node id of each node's parent (0 = root)
    leaves: np.ndarray  # (M,) bool
    descriptors: np.ndarray  # (M, 32) uint8
    weights: np.ndarray  # (M,) float64, 0 for inner nodes
    scoring: int = 0  # L1 norm
    weighting: int = 0  # TF-IDF

    @property
    def words(self) -> int:
        return int(self.leaves.sum())

    def to_text(self) -> str:
        """DBoW2's text format, without a trailing newline."""
        lines = [f"{self.k} {self.levels} {self.scoring} {self.weighting}"]
        for p, leaf, d, w in zip(self.parents, self.leaves, self.descriptors, self.weights):
            lines.append(f"{p} {int(leaf)} {' '.join(map(str, d.tolist()))} {w:.6g}")
        return "\n".join(lines)

    def save(self, path: str | os.PathLike) -> Path:
        path = Path(path)
        with atomic_path(path) as tmp:
            tmp.write_text(self.to_text())
        return path


def build_tree(
    descriptors: np.ndarray,
    image_ids: np.ndarray,
    k: int = 10,
    levels: int = 5,
    seed: int = 0,
    max_iter: int = 30,
    progress: bool = True,
) -> Vocabulary:
    """Hierarchical k-medians on ``descriptors`` ``(n, 32)`` uint8 (``image_ids``: the training
    image of each descriptor, for the IDF weights)."""
    if not (2 <= k <= 20 and 1 <= levels <= 10):  # the ranges ORB-SLAM3's loader accepts
        raise ValueError(f"a vocabulary needs 2 <= k <= 20 and 1 <= levels <= 10, got k={k}, levels={levels}")
    descriptors = np.ascontiguousarray(descriptors, np.uint8)
    n = len(descriptors)
    if n < k:
        raise ValueError(f"{n} descriptors are too few for k={k} clusters")
    rng = np.random.default_rng(seed)
    n_images = int(image_ids.max()) + 1 if n else 0
    parents, leaves, centres, weights = [], [], [], []

    def add(parent: int, centre: np.ndarray, members: np.ndarray, leaf: bool) -> int:
        parents.append(parent)
        leaves.append(leaf)
        centres.append(centre)
        weights.append(math.log((n_images + 1) / len(np.unique(image_ids[members]))) if leaf else 0.0)
        return len(parents)  # node id (the root is 0)

    queue = deque([(0, np.arange(n), 1)])  # (node id, member indices, level of its children)
    bar = tqdm(total=n * levels, desc="vocabulary", unit="desc", disable=not progress)
    while queue:
        node, members, level = queue.popleft()
        sub = descriptors[members]
        if len(members) <= k:
            groups = [members[i : i + 1] for i in range(len(members))]
            group_centres = list(sub)
        else:
            labels, c, nc = kmedians(sub, k, rng.random(k), max_iter, POPCOUNT)
            groups, group_centres = [], []
            for j in range(nc):
                g = members[labels == j]
                if len(g):
                    groups.append(g)
                    group_centres.append(c[j])
        for g, c in zip(groups, group_centres):
            leaf = level >= levels or len(g) == 1
            child = add(node, c, g, leaf)
            if leaf:
                bar.update(len(g) * (levels - level + 1))
            else:
                bar.update(len(g))
                queue.append((child, g, level + 1))
    bar.close()
    return Vocabulary(
        k,
        levels,
        np.asarray(parents, np.int64),
        np.asarray(leaves, bool),
        np.asarray(centres, np.uint8).reshape(-1, DESCRIPTOR_BYTES),
        np.asarray(weights, np.float64),
    )


# --------------------------------------------------------------------------- reading
def _not_a_vocabulary(path: Path, why: str) -> ValueError:
    return ValueError(f"{path}: not a DBoW2 text vocabulary ({why}); build one with {BUILD_COMMAND}")


def _parse_header(path: Path, line: str) -> tuple[int, int, int, int]:
    try:
        k, levels, scoring, weighting = (int(v) for v in line.split())
    except ValueError:
        raise _not_a_vocabulary(path, f"first line {line[:60]!r} is not 'k L scoring weighting'") from None
    # The ranges ORB-SLAM3's loader accepts.
    if not (0 <= k <= 20 and 1 <= levels <= 10 and 0 <= scoring <= 5 and 0 <= weighting <= 3):
        raise _not_a_vocabulary(path, f"header {line.strip()!r} is out of range")
    return k, levels, scoring, weighting


def _check_node(path: Path, line: str, number: int) -> None:
    parts = line.split()
    if len(parts) != DESCRIPTOR_BYTES + 3:
        raise _not_a_vocabulary(
            path, f"line {number} has {len(parts)} fields, a node has {DESCRIPTOR_BYTES + 3}"
        )
    try:
        ints = [int(v) for v in parts[:-1]]
        float(parts[-1])
    except ValueError:
        raise _not_a_vocabulary(path, f"line {number} is not 'parent is_leaf d0..d31 weight'") from None
    if ints[0] < 0 or ints[1] not in (0, 1) or not all(0 <= b <= 255 for b in ints[2:]):
        raise _not_a_vocabulary(path, f"line {number} has a bad parent, leaf flag or descriptor byte")


def check_vocabulary(path: str | os.PathLike) -> Path:
    """Check the header and first node of a text vocabulary (cheap: the official one is 139 MB);
    a one-line ``ValueError`` naming the file otherwise."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: vocabulary not found")
    with open(path, "rb") as f:
        head = [f.readline(), f.readline()]
    try:
        header, first = (h.decode("ascii") for h in head)
    except UnicodeDecodeError:
        raise _not_a_vocabulary(path, "binary content") from None
    _parse_header(path, header)
    if not first.strip():
        raise _not_a_vocabulary(path, "no node after the header")
    _check_node(path, first, 2)
    return path


def read_vocabulary(path: str | os.PathLike) -> Vocabulary:
    """Read a whole text vocabulary (checks every line; for tests and small vocabularies)."""
    path = Path(path)
    check_vocabulary(path)
    lines = path.read_text().split("\n")
    k, levels, scoring, weighting = _parse_header(path, lines[0])
    for number, line in enumerate(lines[1:], start=2):
        _check_node(path, line, number)
    table = np.array([ln.split() for ln in lines[1:]], dtype=object)
    parents = table[:, 0].astype(np.int64)
    if (parents >= np.arange(1, len(parents) + 1)).any():
        bad = int(np.argmax(parents >= np.arange(1, len(parents) + 1))) + 2
        raise _not_a_vocabulary(path, f"line {bad}: a node's parent must come before it")
    return Vocabulary(
        k,
        levels,
        parents,
        table[:, 1].astype(np.int64) > 0,
        table[:, 2:-1].astype(np.int64).astype(np.uint8),
        table[:, -1].astype(np.float64),
        scoring,
        weighting,
    )


# --------------------------------------------------------------------------- lookup
def cache_dir() -> Path:
    """pyorbslam3's vocabulary cache folder (its own rule; it would download ORBvoc.txt there)."""
    env = os.environ.get("PYORBSLAM3_CACHE")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "pyorbslam3"


def find_vocabulary(configured: str | os.PathLike | None) -> Path:
    """The vocabulary to use: ``configured``, then ``$PYORBSLAM3_VOCAB``, then pyorbslam3's cache
    (``cache_dir() / "ORBvoc.txt"``). Nothing is downloaded; when none exists, one error names
    the three places and the builder command."""
    env = os.environ.get(VOCAB_ENV)
    cached = cache_dir() / "ORBvoc.txt"
    places = [
        ("configured", Path(configured) if configured else None),
        (f"${VOCAB_ENV}", Path(env) if env else None),
        ("pyorbslam3 cache", cached),
    ]
    for what, path in places:
        if path is not None and path.is_file():
            return path
        if path is not None and what != "pyorbslam3 cache":
            log.warning("ORB vocabulary: %s path %s does not exist", what, path)
    tried = "; ".join(f"{what}: {path if path else 'not set'}" for what, path in places)
    raise FileNotFoundError(
        f"no ORB vocabulary found ({tried}); build one with {BUILD_COMMAND} and configure it, "
        f"set ${VOCAB_ENV}, or put it at {cached}"
    )


# --------------------------------------------------------------------------- training images
def _sequence_like(path: Path) -> bool:
    """The layouts ``mapping.readers.open_sequence`` recognises."""
    if path.suffix == ".bag":
        return True
    if not path.is_dir():
        return False
    return (
        (path / "metadata.yaml").is_file()
        or (path / "rgb.txt").is_file()
        or any(path.glob("frame-*.color.*"))
        or (path / "rgbd.match").is_file()
        or (path / "color").is_dir()
    )


def training_sources(inputs: Sequence[str | os.PathLike]) -> list:
    """Every candidate training image of ``inputs``, in order: a ``Path`` per image file, a
    ``(sequence, frame index)`` per frame of an RGB-D sequence."""
    from mapping.readers import open_sequence

    items: list = []
    for raw in inputs:
        path = Path(raw)
        if not path.exists():
            raise FileNotFoundError(f"{path}: not found")
        if _sequence_like(path):
            seq = open_sequence(path)
            items += [(seq, i) for i in range(len(seq))]
        elif path.is_dir():
            found = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
            if not found:
                raise ValueError(f"{path}: no images ({', '.join(IMAGE_SUFFIXES)}) and not an RGB-D sequence")
            items += found
        elif path.suffix.lower() in IMAGE_SUFFIXES:
            items.append(path)
        else:
            raise ValueError(f"{path}: not an image ({', '.join(IMAGE_SUFFIXES)}) nor an RGB-D sequence")
    if not items:
        raise ValueError("no training images in " + ", ".join(map(str, inputs)))
    return items


def evenly_spaced(n: int, count: int) -> np.ndarray:
    """``count`` indices spread evenly over ``range(n)`` (all of them when ``count >= n``)."""
    if count >= n:
        return np.arange(n)
    return np.unique(np.round(np.linspace(0, n - 1, count)).astype(np.int64))


def _grey(item) -> tuple[np.ndarray | None, str]:
    if isinstance(item, Path):
        image = cv2.imread(str(item), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise ValueError(f"{item}: unreadable image")
        return image, str(item)
    seq, index = item
    frame = next(iter(seq.frames([index])), None)  # the reader warns about a frame it skips
    if frame is None:
        return None, f"{seq.path} frame {index}"
    return cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY), f"{seq.path} frame {index}"


def orb_descriptors(
    items: list, features: int = 1000, progress: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV ORB descriptors (8 levels, scale 1.2, as ORB-SLAM3 extracts them) of the images:
    ``(descriptors (n, 32) uint8, image index of each)``."""
    orb = cv2.ORB_create(nfeatures=features, scaleFactor=1.2, nlevels=8)
    descs, ids = [], []
    for item in tqdm(items, desc="ORB features", unit="image", disable=not progress):
        image, _ = _grey(item)
        if image is None:
            continue
        _, d = orb.detectAndCompute(image, None)
        if d is None or not len(d):
            continue
        descs.append(d)
        ids.append(np.full(len(d), len(descs) - 1, np.int64))
    if not descs:
        raise ValueError("no ORB features in the training images")
    return np.concatenate(descs), np.concatenate(ids)


def build_vocabulary(
    inputs: Sequence[str | os.PathLike],
    out: str | os.PathLike,
    k: int = 10,
    levels: int = 5,
    images: int = 100,
    features: int = 1000,
    seed: int = 0,
    progress: bool = True,
) -> tuple[Path, dict]:
    """Build and write a vocabulary from ``images`` evenly spaced images of ``inputs``; returns
    the path and a summary (images, descriptors, nodes, words, seconds)."""
    t0 = time.perf_counter()
    items = training_sources(inputs)
    chosen = [items[i] for i in evenly_spaced(len(items), images)]
    desc, ids = orb_descriptors(chosen, features, progress)
    if len(desc) < k:
        raise ValueError(
            f"{len(desc)} ORB descriptors from {', '.join(map(str, inputs))} are too few for k={k}"
        )
    t1 = time.perf_counter()
    vocab = build_tree(desc, ids, k, levels, seed, progress=progress)
    path = vocab.save(out)
    t2 = time.perf_counter()
    summary = {
        "images": int(ids.max()) + 1,
        "descriptors": int(len(desc)),
        "nodes": int(len(vocab.parents)),
        "words": vocab.words,
        "features_s": round(t1 - t0, 2),
        "tree_s": round(t2 - t1, 2),
        "total_s": round(t2 - t0, 2),
    }
    return path, summary


def main(argv: Sequence[str] | None = None) -> None:
    parser = ArgumentParser(
        prog="python -m mapping.vocabulary", description="Build a DBoW2 text vocabulary (ORB) for ORB-SLAM3."
    )
    parser.add_argument("inputs", nargs="+", help="image files, folders of images or RGB-D sequences")
    parser.add_argument("out", help="vocabulary file to write (e.g. ORBvoc.txt)")
    parser.add_argument("--k", type=int, default=10, help="branching factor (default 10)")
    parser.add_argument("--levels", type=int, default=5, help="depth of the tree (default 5)")
    parser.add_argument("--images", type=int, default=100, help="training images, evenly spaced (100)")
    parser.add_argument("--features", type=int, default=1000, help="ORB features per image (default 1000)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    with one_line_errors(parser.prog):
        path, s = build_vocabulary(
            args.inputs, args.out, args.k, args.levels, args.images, args.features, args.seed
        )
    print(
        f"wrote {path}: {s['words']} words, {s['nodes']} nodes (k={args.k}, L={args.levels}) from "
        f"{s['descriptors']} descriptors of {s['images']} images in {s['total_s']} s "
        f"(features {s['features_s']} s, tree {s['tree_s']} s)"
    )


if __name__ == "__main__":
    main()
