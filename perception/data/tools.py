"""Checking and looking at a dataset made by :mod:`pourit_gym.collect`.

:func:`check_dataset` reads *everything* and lists every problem by file
instead of stopping at the first; :func:`contact_sheets` draws one PNG grid per
split (each positive beside its empty-source partner, mask outlined) so a
person can see what the models will learn from.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from perception.data.format import (
    IN_PROGRESS,
    MASK_DIRS,
    SPLITS,
    DatasetError,
    manifest_lines,
    read_image,
    read_manifest,
    read_mask,
)

# --- check -------------------------------------------------------------------------------
# A frame that is nearly one colour, or nearly all black, is a broken render (a NaN light direction, a camera
# looking at nothing), not a picture to learn from. The shipped datasets' frames have a pixel std of about 30.
MIN_PIXEL_STD = 2.0  # over all pixels and channels, in 0-255 grey levels
BLACK_LEVEL = 10  # a pixel is black when no channel exceeds this
MAX_BLACK_FRACTION = 0.95


def degenerate_image(img: np.ndarray) -> str | None:
    """Why ``img`` (H, W, 3 uint8) is degenerate — near-constant or nearly all black — or None if it is not."""
    std = float(img.std())
    if std < MIN_PIXEL_STD:
        return f"degenerate image: near-constant (pixel std {std:.2f} < {MIN_PIXEL_STD:g}, mean {img.mean():.0f})"
    black = float((img.max(axis=-1) <= BLACK_LEVEL).mean())
    if black > MAX_BLACK_FRACTION:
        return f"degenerate image: {black:.0%} of its pixels are black (> {MAX_BLACK_FRACTION:.0%})"
    return None


@dataclass
class Problem:
    file: str
    message: str


@dataclass
class CheckReport:
    root: Path
    problems: list[Problem] = field(default_factory=list)
    sizes: dict[str, int] = field(default_factory=dict)
    labels: dict[str, dict[str, int]] = field(default_factory=dict)
    liquids: dict[str, dict[str, int]] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.problems

    def add(self, file: str | Path, message: str) -> None:
        self.problems.append(Problem(str(file), message))

    def format(self) -> str:
        lines = []
        for split, n in self.sizes.items():
            lab = self.labels.get(split, {})
            liq = ", ".join(f"{k} {v}" for k, v in self.liquids.get(split, {}).items())
            lines.append(f"{split}: {n} images, {lab.get('1', 0)} positive / {lab.get('0', 0)} negative ({liq})")
        for p in self.problems:
            lines.append(f"PROBLEM {p.file}: {p.message}")
        lines.append(f"{self.root}: OK" if self.ok else f"{self.root}: {len(self.problems)} problem(s)")
        return "\n".join(lines)


def _tally(records: list[dict], key: str) -> dict[str, int]:
    out: dict[str, int] = {}
    for r in records:
        out[str(r[key])] = out.get(str(r[key]), 0) + 1
    return dict(sorted(out.items()))


def _check_split(root: Path, split: str, expected: int | None, rep: CheckReport) -> None:
    d = root / split
    try:
        manifest, lines = manifest_lines(d)
    except DatasetError as exc:
        rep.add(d / "manifest.jsonl", str(exc))
        return
    records = []
    for i, rec, problems in lines:  # a bad line is a finding of its own; the rest of the split is still checked
        for problem in problems:
            rep.add(f"{manifest}:{i}", problem)
        if not problems:
            records.append(rec)
    rep.sizes[split] = len(records)
    rep.labels[split] = _tally(records, "label")
    rep.liquids[split] = _tally([r for r in records if r["label"] == 1], "liquid")
    if expected is not None and len(records) != expected:
        rep.add(d / "manifest.jsonl", f"{len(records)} records, dataset.json says {expected}")
    paired = _tally([r for r in records if not r.get("hard_negative")], "label")  # hard negatives come in 0/0 pairs
    if paired.get("1", 0) != paired.get("0", 0):
        rep.add(d / "manifest.jsonl", f"classes not balanced: {paired} (hard negatives aside)")
    by_file = {}
    for r in records:
        if r["file"] in by_file:
            rep.add(d / r["file"], "listed twice in the manifest")
        by_file[r["file"]] = r
    mask_dir = d / MASK_DIRS[split]
    check_masks = split != "train" or mask_dir.is_dir()
    n_read = n_degenerate = 0  # the split's images (not previous frames) read, and how many were degenerate
    for r in records:
        img_path = d / r["file"]
        if not r["file"].startswith("images/"):
            rep.add(img_path, "image path must be under images/")
        if split == "train" and "mask" in r:
            rep.add(img_path, "train records must not reference masks (image-level labels only)")
        partner = by_file.get(r["pair"])
        if partner is None:
            rep.add(img_path, f"pair {r['pair']} is not in the manifest")
        else:
            same_instant = (partner["episode_seed"] == r["episode_seed"] and partner["frame"] == r["frame"]
                            and partner["pair"] == r["file"])
            if r.get("hard_negative"):
                ok, kind = partner.get("hard_negative") and r["label"] == partner["label"] == 0, "hard-negative twin"
            else:
                ok, kind = (not partner.get("hard_negative") and partner["label"] != r["label"]
                            and bool(partner.get("onset_positive")) == bool(r.get("onset_positive")),
                            "opposite-label partner")
            if not (same_instant and ok):
                rep.add(img_path, f"pair {r['pair']} is not its {kind} at the same seed and frame")
        shape = (int(r["camera"]["height"]), int(r["camera"]["width"]))
        for what, path in (("image", img_path), ("previous frame", d / r["prev"])):
            try:
                img = read_image(path)
            except DatasetError as exc:
                rep.add(path, str(exc))
                continue
            if img.shape[:2] != shape:
                rep.add(path, f"{what} is {img.shape[1]}x{img.shape[0]}, manifest says {shape[1]}x{shape[0]}")
            degenerate = degenerate_image(img)
            if degenerate is not None:
                rep.add(path, degenerate if what == "image" else degenerate.replace("image", what, 1))
            if what == "image":
                n_read += 1
                n_degenerate += degenerate is not None
        if check_masks:
            mpath = d / r["mask"] if split != "train" and "mask" in r else mask_dir / Path(r["file"]).name
            try:
                m = read_mask(mpath, shape)
            except DatasetError as exc:
                rep.add(mpath, str(exc))
                continue
            if (r["label"] == 1) != bool(m.any()):
                rep.add(mpath, f"label {r['label']} but the mask has {int(m.sum())} liquid pixels")
    if n_read and n_degenerate == n_read:
        rep.add(d / "images", f"every image of the split is degenerate ({n_degenerate} of {n_read}): the renders are "
                "broken (a NaN or zero light direction? a camera facing nothing?), not data")
    listed = {Path(r["file"]).name for r in records}
    for folder in ("images", "prev", MASK_DIRS[split]):
        if (d / folder).is_dir():
            for p in sorted((d / folder).iterdir()):
                if p.name not in listed:
                    rep.add(p, "file not listed in the manifest")


def check_dataset(root: str | Path) -> CheckReport:
    """Read every file of the dataset; return every problem found, by file."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"dataset directory not found: {root}")
    rep = CheckReport(root)
    sizes: dict[str, int] = {}
    meta = root / "dataset.json"
    if (root / IN_PROGRESS).exists():
        rep.add(root / IN_PROGRESS, "half-made dataset: `pourit collect` was interrupted or failed before it "
                "finished; make it again with `pourit collect --out DIR --overwrite`")
    try:
        sizes = json.loads(meta.read_text())["sizes"]
    except FileNotFoundError:
        rep.add(meta, "missing (the dataset is incomplete: collect did not finish)")
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as exc:
        rep.add(meta, f"malformed: {exc!r}")
    if not isinstance(sizes, dict):
        rep.add(meta, f"malformed: sizes must be an object of split: images, got {sizes!r}")
        sizes = {}
    # a dataset made with `pourit collect --splits` holds only those splits, and dataset.json says which
    splits = [s for s in SPLITS if s in sizes] or list(SPLITS)
    for split in splits:
        _check_split(root, split, sizes.get(split), rep)
    return rep


# --- contact sheets --------------------------------------------------------------------------
def _tile(rgb: np.ndarray, mask: np.ndarray | None, caption: str, size: int) -> np.ndarray:
    img = cv2.resize(rgb, (size, size), interpolation=cv2.INTER_AREA)
    if mask is not None and mask.any():
        m = cv2.resize(mask.astype(np.uint8), (size, size), interpolation=cv2.INTER_NEAREST)
        m = cv2.dilate(m, np.ones((7, 7), np.uint8))  # outline around the stream, not over it: it stays visible
        contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(img, contours, -1, (255, 0, 255), 1)
    cv2.rectangle(img, (0, 0), (size - 1, 15), (0, 0, 0), -1)
    cv2.putText(img, caption, (3, 11), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def contact_sheet(root: str | Path, split: str, n: int = 48, seed: int = 0, tile: int = 256) -> np.ndarray:
    """An RGB grid of ``n`` images: random positives (spread over the liquids), each beside its partner."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; expected one of {list(SPLITS)}")
    if n < 2 or n % 2:
        raise ValueError(f"n must be an even number >= 2 (positive + partner), got {n}")
    d = Path(root) / split
    records = read_manifest(d)
    by_file = {r["file"]: r for r in records}
    rng = np.random.default_rng(seed)
    by_liquid: dict[str, list[dict]] = {}
    for r in records:
        if r["label"] == 1:
            by_liquid.setdefault(r["liquid"], []).append(r)
    queues = [list(rng.permutation(len(v))) for v in by_liquid.values()]
    groups = list(by_liquid.values())
    picks: list[dict] = []
    while len(picks) < n // 2 and any(queues):  # round-robin over liquids: clear and opaque both show
        for g, q in zip(groups, queues):
            if q and len(picks) < n // 2:
                picks.append(g[q.pop()])
    cols = 8
    tiles = []
    mask_dir = d / MASK_DIRS[split]
    for pos in picks:
        for r in (pos, by_file.get(pos["pair"])):
            if r is None:
                continue
            mpath = mask_dir / Path(r["file"]).name
            mask = read_mask(mpath) if mpath.is_file() else None
            sign = "+" if r["label"] else "-"
            caption = f"{sign} {r['liquid']} {r['kind']} f{r['frame']}"
            tiles.append(_tile(read_image(d / r["file"]), mask, caption, tile))
    if not tiles:
        raise DatasetError(f"{d / 'manifest.jsonl'}: no positive images to show")
    rows = -(-len(tiles) // cols)
    sheet = np.full((rows * tile, cols * tile, 3), 255, np.uint8)
    for i, t in enumerate(tiles):
        y, x = divmod(i, cols)
        sheet[y * tile:(y + 1) * tile, x * tile:(x + 1) * tile] = t
    return sheet


def contact_sheets(root: str | Path, out: str | Path | None = None, n: int = 48, seed: int = 0) -> list[Path]:
    """One PNG per split in ``out`` (default ``ROOT/contact_sheets``)."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"dataset directory not found: {root}")
    out = Path(out) if out is not None else root / "contact_sheets"
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for split in SPLITS:
        path = out / f"{split}.png"
        cv2.imwrite(str(path), cv2.cvtColor(contact_sheet(root, split, n, seed), cv2.COLOR_RGB2BGR))
        paths.append(path)
    return paths
