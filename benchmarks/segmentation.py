"""Liquid segmentation on the sim dataset: the paper's Tab. 1 / Tab. 4 layout, plus perception speed.

    python -m benchmarks.segmentation --dataset data/pourit_sim --methods pourit cam-mitb0 --json results/seg.json
    python -m benchmarks.segmentation --dataset data/my_scene --split test_unseen --methods flow
    python -m benchmarks.segmentation --dataset data/pourit_sim --data-for test_seen=data/pourit_test \
        --data-for test_unseen=data/pourit_test   # a split read from another dataset (test splits collected again)

Rows are methods, columns the ``test_seen`` and ``test_unseen`` splits; each cell
is the mIoU of docs/evaluation.md (mean over σ ∈ {0.5, 0.7} of the mean of background and
liquid IoU, one confusion matrix per split over all its pixels). Every method is
a segmenter with ``predict(rgb) -> result with .cam`` (the score map), run on the
un-augmented test images. The timing column is the perception step — one 256²
RGB frame in, mask out, batch 1 — median over frames, next to the paper's 15 Hz
on an RTX 2070; and the median over the frames whose ground truth holds liquid,
since a dense model whose classifier says "no liquid" skips its decoder
(:meth:`perception.models.decoder.DenseLiquidNet.score_map`): a pour's stream
frames are the slow ones, and the rate a controller can count on is theirs.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks.machine import command_line, machine_description
from benchmarks.report import segmentation_table
from perception.data.datasets import LiquidSegmentationDataset
from perception.data.format import read_image
from perception.factory import make_perception
from perception.io.output_files import check_writable, write_text_atomic
from perception.metrics import ConfusionMeter
from perception.registry import MODELS, check_key, models_in
from perception.segmenter import LearnedSegmenter

SPLITS = ("test_seen", "test_unseen")  # the table's columns by default
SCORED_SPLITS = (*SPLITS, "validation")  # validation: where choices are made, scored on request
SEGMENTERS = {k: m for k, m in MODELS.items() if m.kind != "builtin"}  # the models that make a mask from an image
DEFAULT_METHODS: tuple[str, ...] = models_in("segmentation")  # the rows, in registry order


def make_segmenter(name: str, checkpoints: dict[str, str]):
    if name in checkpoints:
        return LearnedSegmenter(checkpoints[name])
    return make_perception(check_key(name, SEGMENTERS, "method"))


def run_segmenter(segmenter, rgb: np.ndarray, record: dict, prev: np.ndarray | None = None):
    """One perception step, given what the robot has at that frame, as the env gives it.

    Segmenters that use the estimated poses (``predict_with_poses``) get the record's
    camera and pose estimates; motion-based ones (``predict_pair``) the previous
    control step's frame; the rest just the image.
    """
    if prev is not None and hasattr(segmenter, "predict_pair"):
        return segmenter.predict_pair(prev, rgb)
    if hasattr(segmenter, "predict_with_poses"):
        cam, est = record["camera"], record["pose_estimates"]
        return segmenter.predict_with_poses(rgb, cam["K"], cam["T_world_cam"], est["source"], est["target"])
    return segmenter.predict(rgb)


def evaluate_split(segmenter, root: Path, split: str, limit: int | None
                   ) -> tuple[ConfusionMeter, list[float], list[bool]]:
    """The split's confusion matrix, each frame's perception time, and whether its ground truth holds liquid."""
    ds = LiquidSegmentationDataset(root, split)
    meter, times, wet = ConfusionMeter(), [], []
    n = len(ds) if limit is None else min(limit, len(ds))
    for i in range(n):
        rec = ds.records[i]
        rgb = read_image(ds.dir / rec["file"])
        mask = np.asarray(ds[i]["mask"])
        prev = read_image(ds.dir / rec["prev"]) if hasattr(segmenter, "predict_pair") else None
        t0 = time.perf_counter()
        res = run_segmenter(segmenter, rgb, rec, prev)
        times.append(time.perf_counter() - t0)
        truth = mask == 1
        wet.append(bool(truth.any()))
        meter.update(res.cam, truth)
    return meter, times, wet


def _methods_epilog() -> str:
    """The method names and what each is, read from the registry (a registered method is listed at once)."""
    lines = ["methods (--methods NAME ...):"]
    lines += [f"  {name:<17} {model.label}" for name, model in SEGMENTERS.items()]
    lines.append("  NAME              a checkpoint of your own, given as --checkpoint NAME=PATH")
    return "\n".join(lines)


def data_roots(items: list[str], roots: dict[str, Path], key: str = "SPLIT") -> dict[str, Path]:
    """``roots`` (a dataset root per split or column) with each ``--data-for KEY=ROOT`` of ``items`` in place of its
    key's root; a malformed item or an unknown key is a ValueError naming it."""
    out = dict(roots)
    for item in items:
        name, sep, root = item.partition("=")
        if not sep or name not in out or not root:
            raise ValueError(f"--data-for wants {key}=ROOT with {key} one of {', '.join(out)}, got {item!r}")
        out[name] = Path(root)
    return out


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, epilog=_methods_epilog(),
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dataset", type=Path, default=Path("data/pourit_sim"), help="dataset root")
    parser.add_argument("--data-for", action="append", default=[], metavar="SPLIT=ROOT",
                        help="read one split from another dataset root (repeatable; for example test splits "
                             "collected again: --data-for test_seen=data/pourit_test)")
    parser.add_argument("--methods", nargs="+", default=list(DEFAULT_METHODS),
                        help=f"methods (rows): {', '.join(SEGMENTERS)}, or a NAME given by --checkpoint "
                             f"(default: {' '.join(DEFAULT_METHODS)}; all listed below)")
    parser.add_argument("--split", nargs="+", choices=SCORED_SPLITS, default=list(SPLITS), dest="splits",
                        help=f"split(s) to score (columns; default: {' '.join(SPLITS)}; 'validation' for tuning)")
    parser.add_argument(
        "--checkpoint",
        action="append",
        default=[],
        metavar="NAME=PATH",
        help="evaluate a checkpoint of your own under NAME (repeatable)",
    )
    parser.add_argument("--limit", type=int, default=None, help="images per split (default: all)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads for the timing (default: 2)")
    parser.add_argument("--json", type=Path, default=None, help="write the results as JSON here")
    args = parser.parse_args(argv)
    bad = [c for c in args.checkpoint if "=" not in c]
    if bad:
        parser.error(f"--checkpoint wants NAME=PATH, got {bad[0]!r}")
    checkpoints = dict(c.split("=", 1) for c in args.checkpoint)
    splits = [s for s in SCORED_SPLITS if s in args.splits]
    try:
        roots = data_roots(args.data_for, {split: args.dataset for split in splits})
    except ValueError as exc:
        parser.error(f"{exc} (the scored splits)")
    for m in args.methods:  # before any model is built or any image read
        if m not in checkpoints:
            try:
                check_key(m, SEGMENTERS, "method")
            except ValueError as exc:
                parser.error(f"{exc}; or a NAME given by --checkpoint NAME=PATH")
    if args.json:
        check_writable(args.json, "--json")
    torch.set_num_threads(args.threads)
    results: dict = {"dataset": str(args.dataset), "data": {split: str(root) for split, root in roots.items()},
                     "machine": machine_description(), "threads": args.threads,
                     "command": command_line("benchmarks.segmentation", argv),
                     "splits": splits, "rows": {}}
    for name in args.methods:
        seg = make_segmenter(name, checkpoints)
        row, all_times, all_wet = {}, [], []
        for split in splits:
            meter, times, wet = evaluate_split(seg, roots[split], split, args.limit)
            row[split] = meter.report()
            all_times += times[1:]  # the first call includes one-off start-up
            all_wet += wet[1:]
        row["perception_ms"] = 1000 * float(np.median(all_times))
        row["perception_hz"] = 1.0 / float(np.median(all_times))
        wet_times = [t for t, w in zip(all_times, all_wet) if w]
        row["perception_ms_liquid"] = 1000 * float(np.median(wet_times)) if wet_times else None
        row["frames_timed"], row["liquid_frames_timed"] = len(all_times), len(wet_times)
        results["rows"][name] = row
    shown = ", ".join(sorted({str(r) for r in roots.values()}))
    lines = [f"Liquid segmentation mIoU (%) on {shown} — {machine_description()}, {args.threads} threads",
             "", segmentation_table(results)]
    md = "\n".join(lines)
    print(md)
    if args.json:
        write_text_atomic(args.json, json.dumps(results, indent=2))
        write_text_atomic(args.json.with_suffix(".md"), md + "\n")
    return results


if __name__ == "__main__":
    main()
