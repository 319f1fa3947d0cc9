"""PyTorch Datasets over the PourIt! sim dataset (made by ``pourit collect``).

* :class:`LiquidClassificationDataset` — images and image-level labels only:
  what the weakly supervised methods (CAM, AFA-style, PourIt!) train on. It is
  mask-free by construction: it resolves paths only under ``images/`` (and
  ``prev/`` when asked) and its reader refuses anything else, so no code path
  can open a mask, even by mistake (``tests/test_dataset.py`` enforces it).
* :class:`LiquidSegmentationDataset` — image + ground-truth mask, for the test
  splits, and for ``train`` only with ``full_supervision=True`` (the fully
  supervised upper bound, reading ``train/masks_full_supervision``).

Augmentation follows the paper's reference code: random rescale in
[1.0, 1.1], horizontal flip, random crop; optionally colour jitter
(:mod:`perception.data.colour`); then ImageNet normalisation (the reference code's
constants, kept so that its hyper-parameters carry over even though the models
here are trained from scratch). Random draws come from torch's generator (or the
one passed in), which ``DataLoader`` seeds per worker — numpy's global state
would give every worker the same crops.

A positive and its empty twin can share one draw: index the dataset with a
:class:`DrawRequest` (what :class:`perception.training.loop.PairedBatchSampler` yields
with ``shared_draws``) and the item's augmentation comes from a generator seeded
by the request, and its ROI from the request's anchor record (the positive's), so
both twins get the same box, rescale, crop, flip and colour (docs/evaluation.md: image-level
use of the twin; no loss compares them pixel by pixel).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from perception.data.colour import ColourJitter
from perception.data.format import (
    IGNORE_INDEX,  # mask value of padded pixels (crop larger than the rescaled image); re-exported
    MASK_DIRS,
    SPLITS,
    DatasetError,
    read_image,
    read_manifest,
    read_mask,
)
from perception.geometry.body import source_body_mask
from perception.geometry.roi import Box, RoiSpec, crop_roi, liquid_roi

MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)

__all__ = [
    "MEAN", "STD", "IGNORE_INDEX", "DatasetError", "Augment", "Geometry", "DrawRequest", "normalise", "denormalise",
    "record_roi", "has_split", "LiquidClassificationDataset", "LiquidSegmentationDataset",
]


def normalise(rgb: np.ndarray) -> torch.Tensor:
    """(H, W, 3) uint8 RGB -> (3, H, W) float32, ImageNet-normalised."""
    x = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float().div_(255.0)
    return (x - torch.tensor(MEAN).view(3, 1, 1)) / torch.tensor(STD).view(3, 1, 1)


def denormalise(x: torch.Tensor) -> np.ndarray:
    """Inverse of :func:`normalise`, for looking at batches."""
    x = x.detach().cpu() * torch.tensor(STD).view(3, 1, 1) + torch.tensor(MEAN).view(3, 1, 1)
    return (x.clamp(0, 1) * 255).round().byte().permute(1, 2, 0).numpy()


class DrawRequest(NamedTuple):
    """A dataset index that brings its own augmentation draw (one per pair and epoch, from the sampler).

    ``seed`` seeds the item's augmentation generator; ``anchor`` is the record whose pose-guided ROI the item is
    cropped with. A positive and its twin get the same seed and anchor (the positive), hence the same augmentation.
    """

    index: int
    seed: int
    anchor: int


@dataclass(frozen=True)
class Geometry:
    """One rescale + flip + crop draw of :class:`Augment` (what a twin must share)."""

    size: tuple[int, int]  # (h, w) after the rescale
    y0: int
    x0: int
    flip: bool


@dataclass(frozen=True)
class Augment:
    """Random rescale, horizontal flip, random crop — the same draw for every array of one sample — and, when
    ``colour`` is given, one colour draw for every image of it (after the geometry)."""

    scale: tuple[float, float] = (1.0, 1.1)
    crop: int = 256
    flip: bool = True
    colour: ColourJitter | None = None

    def __post_init__(self) -> None:
        lo, hi = self.scale
        if not 0.1 <= lo <= hi <= 10.0:
            raise ValueError(f"Augment.scale must be a range 0.1 <= lo <= hi <= 10, got {self.scale!r}")
        if not 8 <= self.crop <= 4096:
            raise ValueError(f"Augment.crop must be in [8, 4096] px, got {self.crop!r}")

    def __call__(
        self, images: list[np.ndarray], masks: list[np.ndarray], generator: torch.Generator | None = None
    ) -> tuple[list[np.ndarray], list[np.ndarray]]:
        return self.apply(self.draw(images[0].shape[:2], generator), images, masks)

    def draw(self, image_shape: tuple[int, int], generator: torch.Generator | None = None) -> Geometry:
        """Rescale, flip and crop corner, in this order from ``generator``."""
        g = generator
        lo, hi = self.scale
        s = lo + (hi - lo) * float(torch.rand((), generator=g))
        flip = self.flip and bool(torch.rand((), generator=g) < 0.5)
        h, w = image_shape
        nh, nw = max(1, round(h * s)), max(1, round(w * s))
        c = self.crop
        y0 = int(torch.randint(0, max(nh - c, 0) + 1, (), generator=g))
        x0 = int(torch.randint(0, max(nw - c, 0) + 1, (), generator=g))
        return Geometry((nh, nw), y0, x0, flip)

    def apply(
        self, geo: Geometry, images: list[np.ndarray], masks: list[np.ndarray]
    ) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """The drawn geometry on every image (bilinear) and mask (nearest, padding ignored)."""
        (nh, nw), c = geo.size, self.crop

        def geom(a: np.ndarray, interp: int, fill: int) -> np.ndarray:
            a = cv2.resize(a, (nw, nh), interpolation=interp) if (nh, nw) != a.shape[:2] else a
            if geo.flip:
                a = a[:, ::-1]
            a = a[geo.y0:geo.y0 + c, geo.x0:geo.x0 + c]
            if a.shape[0] < c or a.shape[1] < c:  # smaller than the crop: pad bottom/right
                pad = [(0, c - a.shape[0]), (0, c - a.shape[1])] + [(0, 0)] * (a.ndim - 2)
                a = np.pad(a, pad, constant_values=fill)
            return np.ascontiguousarray(a)

        return (
            [geom(a, cv2.INTER_LINEAR, 0) for a in images],
            [geom(m, cv2.INTER_NEAREST, IGNORE_INDEX) for m in masks],
        )

    def recolour(self, images: list[np.ndarray], generator: torch.Generator | None = None) -> list[np.ndarray]:
        """One colour draw on every image of a sample; no draw at all (the stream untouched) without ``colour``."""
        return images if self.colour is None else self.colour(images, generator)

    def jitter_box(
        self, box: Box, image_shape: tuple[int, int], generator: torch.Generator | None = None
    ) -> tuple[Box, bool]:
        """The ROI version of rescale + crop: a box up to ``scale[1]``× larger, shifted at random
        so that it still holds the original box (and stays inside the image); plus a flip draw."""
        g = generator
        lo, hi = self.scale
        s = lo + (hi - lo) * float(torch.rand((), generator=g))
        flip = self.flip and bool(torch.rand((), generator=g) < 0.5)
        h, w = image_shape
        side = int(min(round(box.side * s), h, w))
        extra = side - box.side

        def start(a0: int, limit: int) -> int:
            first, last = max(0, a0 - extra), min(a0, limit - side)
            return first + int(torch.randint(0, max(last - first, 0) + 1, (), generator=g))

        return Box(start(box.x0, w), start(box.y0, h), side), flip


def record_roi(record: dict, spec: RoiSpec, image_shape: tuple[int, int]) -> Box:
    """The pose-guided ROI of a manifest record (its camera and *estimated* poses)."""
    try:
        cam, est = record["camera"], record["pose_estimates"]
        return liquid_roi(cam["K"], cam["T_world_cam"], est["source"], est["target"], image_shape, spec)
    except (KeyError, TypeError, ValueError) as e:
        raise DatasetError(f"record {record.get('file')!r} has no usable camera/pose_estimates for the ROI: {e}") from e


def record_source_body(record: dict, box: Box, size: int, radial_scale: float) -> torch.Tensor:
    """(size, size) bool: a manifest record's estimated source body (:func:`perception.geometry.body.source_body_mask`,
    its radius times ``radial_scale``) in the crop of ``box`` — pose metadata, as the ROI is, never a label."""
    try:
        cam = record["camera"]
        full = source_body_mask(cam["K"], cam["T_world_cam"], record["pose_estimates"]["source"],
                                (int(cam["height"]), int(cam["width"])), radial_scale)
    except (KeyError, TypeError, ValueError) as e:
        raise DatasetError(f"record {record.get('file')!r} has no usable camera/source estimate for the source "
                           f"body: {e}") from e
    x0, y0, s = box.as_tuple()
    crop = cv2.resize(full[y0 : y0 + s, x0 : x0 + s].astype(np.uint8), (size, size), interpolation=cv2.INTER_NEAREST)
    return torch.from_numpy(crop.astype(bool))


def has_split(root: str | Path, split: str) -> bool:
    """Whether the dataset at ``root`` holds ``split`` (a known split name with a manifest): an optional split
    (``validation``) is used where a dataset has it."""
    return split in SPLITS and (Path(root) / split / "manifest.jsonl").is_file()


def _draw_source(i: int | DrawRequest, generator: torch.Generator | None) -> tuple[int, int, torch.Generator | None]:
    """(record index, index of the record whose ROI to crop, generator of the augmentation draws) of a request."""
    if isinstance(i, DrawRequest):
        return int(i.index), int(i.anchor), torch.Generator().manual_seed(int(i.seed))
    return int(i), int(i), generator


def _split_dir(root: str | Path, split: str) -> Path:
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; expected one of {list(SPLITS)}")
    d = Path(root) / split
    if not d.is_dir():
        raise DatasetError(f"split folder not found: {d} (make the dataset with `pourit collect`)")
    return d


def _split_records(split_dir: Path, hard_negatives: bool, onset_positives: bool = False) -> list[dict[str, Any]]:
    """The split's records; the hard negatives (``"hard_negative": true``) and the onset positives
    (``"onset_positive": true``, both records of the pair) only when asked for, so that a recipe without them reads
    exactly the records it always read."""
    records = read_manifest(split_dir)
    return [r for r in records if (hard_negatives or not r.get("hard_negative"))
            and (onset_positives or not r.get("onset_positive"))]


class LiquidClassificationDataset(Dataset):
    """Images with image-level labels (1 = liquid flowing). Never touches a mask.

    Items: ``{"image": (3, H, W) float32, "label": () float32, "index": int}``,
    plus ``"prev"`` (the previous control step's frame, same augmentation) when
    ``return_prev``, for methods that use motion; ``"box"`` (the ROI) for ROI crops;
    ``"source_body"`` ((H, W) bool: the estimated source body in the crop, its radius times ``source_body``) when
    ``source_body`` > 0 — pose metadata the robot has, not a label; and, when augmenting, what was drawn:
    ``"flip"``, and ``"crop"`` (rescaled h, w, y0, x0) for whole frames. Index it with an int or a :class:`DrawRequest`.
    """

    _ALLOWED = ("images", "prev")

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        augment: Augment | bool = True,
        return_prev: bool = False,
        generator: torch.Generator | None = None,
        roi: RoiSpec | None = None,
        roi_size: int = 128,
        hard_negatives: bool = False,
        onset_positives: bool = False,
        source_body: float = 0.0,
    ) -> None:
        self.dir = _split_dir(root, split)
        self.records = _split_records(self.dir, hard_negatives, onset_positives)
        self.augment = Augment() if augment is True else (augment or None)
        self.return_prev = return_prev
        if source_body and roi is None:
            raise ValueError(f"source_body {source_body!r} is a mask of the ROI crop: it needs roi set")
        self.source_body = source_body
        self.roi, self.roi_size = roi, roi_size
        self.generator = generator
        self.labels = np.array([r["label"] for r in self.records], dtype=np.int64)
        for r in self.records:
            for key, folder in (("file", "images"), ("prev", "prev")):
                if Path(r[key]).parts[0] != folder:
                    raise DatasetError(f"{self.dir / 'manifest.jsonl'}: {key} {r[key]!r} is not under {folder}/")

    def __len__(self) -> int:
        return len(self.records)

    def _read(self, rel: str) -> np.ndarray:
        """The only file access of this class: refuses any path outside images/ and prev/."""
        path = (self.dir / rel).resolve()
        if path.parent not in {(self.dir / a).resolve() for a in self._ALLOWED}:
            raise DatasetError(f"the weakly supervised dataset may read only images/ and prev/, not {path}")
        return read_image(path)

    def __getitem__(self, i: int | DrawRequest) -> dict[str, Any]:
        i, anchor, g = _draw_source(i, self.generator)
        r = self.records[i]
        images = [self._read(r["file"])] + ([self._read(r["prev"])] if self.return_prev else [])
        box, geometry = None, {}
        if self.roi is not None:
            box, flip = record_roi(self.records[anchor], self.roi, images[0].shape[:2]), False
            if self.augment is not None:
                box, flip = self.augment.jitter_box(box, images[0].shape[:2], g)
            images = [crop_roi(a, box, self.roi_size) for a in images]
            if flip:
                images = [np.ascontiguousarray(a[:, ::-1]) for a in images]
            geometry = {"flip": torch.tensor(flip)} if self.augment is not None else {}
        elif self.augment is not None:
            geo = self.augment.draw(images[0].shape[:2], g)
            images, _ = self.augment.apply(geo, images, [])
            geometry = {"flip": torch.tensor(geo.flip), "crop": torch.tensor([*geo.size, geo.y0, geo.x0])}
        if self.augment is not None:
            images = self.augment.recolour(images, g)
        item = {"image": normalise(images[0]), "label": torch.tensor(float(r["label"])), "index": i, **geometry}
        if box is not None:
            item["box"] = torch.tensor(box.as_tuple())
        if self.source_body:
            body = record_source_body(r, box, images[0].shape[0], self.source_body)
            item["source_body"] = body.flip(-1) if bool(geometry.get("flip", False)) else body
        if self.return_prev:
            item["prev"] = normalise(images[1])
        return item


class LiquidSegmentationDataset(Dataset):
    """Image + ground-truth liquid mask, for evaluation (and the fully supervised upper bound).

    Items: ``{"image": (3, H, W) float32, "mask": (H, W) int64 in {0, 1, IGNORE_INDEX},
    "label": () float32, "index": int}`` (ROI crops add ``"crop_mask"`` and ``"box"``; augmented items
    ``"flip"`` and, whole frames, ``"crop"``). No augmentation unless given one; an int or a
    :class:`DrawRequest` indexes it.
    """

    def __init__(
        self,
        root: str | Path,
        split: str = "test_seen",
        augment: Augment | bool = False,
        full_supervision: bool = False,
        generator: torch.Generator | None = None,
        roi: RoiSpec | None = None,
        roi_size: int = 128,
        hard_negatives: bool = False,
        onset_positives: bool = False,
    ) -> None:
        if split == "train" and not full_supervision:
            raise ValueError(
                "train masks are for the fully supervised upper bound only: pass full_supervision=True, "
                "or use LiquidClassificationDataset for weak supervision"
            )
        self.dir = _split_dir(root, split)
        self.records = _split_records(self.dir, hard_negatives, onset_positives)
        self.mask_dir = self.dir / MASK_DIRS[split]
        self.augment = Augment() if augment is True else (augment or None)
        self.generator = generator
        self.roi, self.roi_size = roi, roi_size

    def __len__(self) -> int:
        return len(self.records)

    def mask_path(self, i: int) -> Path:
        return self.mask_dir / Path(self.records[i]["file"]).name

    def __getitem__(self, i: int | DrawRequest) -> dict[str, Any]:
        i, anchor, g = _draw_source(i, self.generator)
        r = self.records[i]
        img = read_image(self.dir / r["file"])
        mask = read_mask(self.mask_path(i), img.shape[:2]).astype(np.uint8)
        geometry: dict[str, torch.Tensor] = {}  # what was drawn, recorded for the twin checks
        if self.roi is not None:
            box, flip = record_roi(self.records[anchor], self.roi, img.shape[:2]), False
            if self.augment is not None:
                box, flip = self.augment.jitter_box(box, img.shape[:2], g)
                geometry = {"flip": torch.tensor(flip)}
            crop = crop_roi(img, box, self.roi_size)
            crop_mask = cv2.resize(mask[box.y0 : box.y0 + box.side, box.x0 : box.x0 + box.side],
                                   (self.roi_size, self.roi_size), interpolation=cv2.INTER_NEAREST)
            if flip:
                crop, crop_mask = crop[:, ::-1], crop_mask[:, ::-1]
            item = {
                "image": crop,
                "mask": torch.from_numpy(mask.astype(np.int64)),  # full frame, for the metric
                "crop_mask": torch.from_numpy(crop_mask.astype(np.int64)),  # the input's view, for training
                "box": torch.tensor(box.as_tuple()),
            }
        else:
            if self.augment is not None:
                geo = self.augment.draw(img.shape[:2], g)
                (img,), (mask,) = self.augment.apply(geo, [img], [mask])
                geometry = {"flip": torch.tensor(geo.flip), "crop": torch.tensor([*geo.size, geo.y0, geo.x0])}
            item = {"image": img, "mask": torch.from_numpy(mask.astype(np.int64))}
        if self.augment is not None:
            (item["image"],) = self.augment.recolour([item["image"]], g)
        item["image"] = normalise(item["image"])
        return {**item, "label": torch.tensor(float(r["label"])), "index": i, **geometry}
