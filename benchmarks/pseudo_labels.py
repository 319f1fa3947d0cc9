"""How good a stage-1 teacher's pseudo labels are, band by band, on the validation split — no training needed.

    python -m benchmarks.pseudo_labels --teacher runs/pourit_cnn_s0/model.pt --band 0.35 0.55 --band 0.15 0.45
    python -m benchmarks.pseudo_labels --teacher runs/pourit_cnn_s0/model.pt --band 0.15 0.45 --par-colour-scale 0.15

Stage 2 (``perception/methods/self_training.py``) learns from the teacher's label-gated CAM after PAR refinement,
thresholded into liquid (>= high), background (< low) and ignored (between). Its student can only be as good as
those labels, so the band is chosen here, where the masks say what each choice costs: of the true liquid pixels,
how many become liquid, ignored, or — the harmful error — background; and how many of the pixels labelled liquid
are liquid (precision). The teacher's CAM and the refinement are the training code's own
(:class:`perception.methods.teacher.Teacher`, :func:`perception.cam.refinement.refine_cam`), on the
un-augmented ROI crops of
the split's positive frames (a negative frame is all background by its label, whatever the band).

Choose on ``validation`` (the default); the test splits are there to report, never to tune (docs/evaluation.md).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from perception.cam.refinement import PixelAdaptiveRefinement, refine_cam
from perception.data.datasets import LiquidSegmentationDataset, record_roi, record_source_body
from perception.io.output_files import check_writable, write_text_atomic
from perception.methods.base import CamMethod
from perception.methods.loader import make_method
from perception.methods.self_training import SelfTraining
from perception.methods.teacher import Teacher, frozen_teacher
from perception.training.checkpoint_config import read_checkpoint_config

THRESHOLDS = (0.15, 0.25, 0.35, 0.45, 0.55, 0.65)


def load_cam_model(path: Path, what: str = "--teacher") -> Teacher:
    """A stage-1 checkpoint (or a stage-2 one, for a further round) as the teacher it would be (eval, frozen);
    errors name it as ``what``."""
    if not path.is_file():
        raise ValueError(f"{what} {str(path)!r} not found")
    cfg = read_checkpoint_config(path, f"{what} {str(path)!r}:")
    method = make_method(cfg)
    if not isinstance(method, (CamMethod, SelfTraining)):
        raise ValueError(f"{what} {str(path)!r} is a {cfg.method!r} model: a teacher is a CAM method's "
                         "(or a stage-2 student's, for a further round)")
    return frozen_teacher(method, path)


@torch.no_grad()
def positive_maps(teacher: Teacher, dataset: str | Path, split: str, limit: int | None = None,
                  batch: int = 16, refine: bool = True, par_colour_scale: float = 0.3,
                  par_resolution: float = 0.5) -> tuple[torch.Tensor, torch.Tensor]:
    """The teacher's maps (N, S, S) of the split's positives, refined by PAR as a student with that
    ``par_colour_scale`` and ``par_resolution`` would (``refine=False``: the CAM as it is), and their true liquid
    masks (N, S, S) bool."""
    cfg = teacher.method.cfg
    ds = LiquidSegmentationDataset(dataset, split, roi=cfg.roi_spec, roi_size=cfg.image_size)
    positives = [i for i, r in enumerate(ds.records) if r.get("label") == 1][:limit]
    if not positives:
        raise ValueError(f"split {split!r} of {str(dataset)!r} has no positive frames")
    par, maps, masks = PixelAdaptiveRefinement(w_rgb=par_colour_scale), [], []
    key = "crop_mask" if cfg.roi else "mask"
    for start in range(0, len(positives), batch):
        items = [ds[i] for i in positives[start:start + batch]]
        images = torch.stack([it["image"] for it in items])
        labels = torch.ones(len(items), 1)
        cam = teacher.cam(images, labels)
        maps.append(refine_cam(par, images, cam, labels.reshape(-1) > 0.5, par_resolution) if refine else cam)
        masks.append(torch.stack([it[key] for it in items]) == 1)
    return torch.cat(maps), torch.cat(masks)


def positive_bodies(teacher: Teacher, dataset: str | Path, split: str, radial_scale: float,
                    limit: int | None = None) -> torch.Tensor:
    """(N, S, S) bool: the estimated source body of each of the split's positives (as :func:`positive_maps` orders
    them) in its ROI crop, its radius times ``radial_scale`` — what a student with ``body_background`` labels
    background."""
    cfg = teacher.method.cfg
    if not cfg.roi:
        raise ValueError("the source body is a mask of the ROI crop: the teacher reads whole frames")
    ds = LiquidSegmentationDataset(dataset, split, roi=cfg.roi_spec, roi_size=cfg.image_size)
    bodies = []
    for r in (r for r in ds.records if r.get("label") == 1):
        if limit is not None and len(bodies) == limit:
            break
        shape = (int(r["camera"]["height"]), int(r["camera"]["width"]))  # the frame's, without reading it
        bodies.append(record_source_body(r, record_roi(r, cfg.roi_spec, shape), cfg.image_size, radial_scale))
    return torch.stack(bodies)


def false_liquid_report(refined: torch.Tensor, truth: torch.Tensor, bodies: torch.Tensor,
                        threshold: float = 0.5) -> dict[str, float]:
    """The map's false liquid at ``threshold``: pixels a frame, and the share of them inside the source body."""
    false = (refined >= threshold) & ~truth
    return {"threshold": threshold, "false_liquid_per_frame": int(false.sum()) / max(len(false), 1),
            "inside_body": 100 * int((false & bodies).sum()) / max(int(false.sum()), 1),
            "true_liquid_inside_body": 100 * int((truth & bodies).sum()) / max(int(truth.sum()), 1)}


def band_report(refined: torch.Tensor, truth: torch.Tensor, low: float, high: float) -> dict[str, float]:
    """Percentages: true liquid pixels labelled liquid / ignored / background, and the liquid labels' precision."""
    liquid, background = refined >= high, refined < low
    n_true = max(int(truth.sum()), 1)
    labelled = max(int(liquid.sum()), 1)
    return {
        "low": low, "high": high,
        "liquid_recall": 100 * int((liquid & truth).sum()) / n_true,
        "liquid_ignored": 100 * int((~liquid & ~background & truth).sum()) / n_true,
        "liquid_as_background": 100 * int((background & truth).sum()) / n_true,
        "precision": 100 * int((liquid & truth).sum()) / labelled,
        "liquid_iou": 100 * int((liquid & truth).sum()) / max(int((liquid | truth).sum()), 1),
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--teacher", type=Path, required=True,
                        help="a stage-1 (CAM method) model.pt, or a stage-2 one (a further round's teacher)")
    parser.add_argument("--dataset", type=Path, default=Path("data/pourit_sim"), help="dataset root")
    parser.add_argument("--split", default="validation", choices=("validation", "test_seen", "test_unseen"),
                        help="where to measure (default validation: the split choices are made on)")
    parser.add_argument("--band", nargs=2, type=float, action="append", default=[], metavar=("LOW", "HIGH"),
                        help="a (pseudo_low, pseudo_high) band to report (repeatable)")
    parser.add_argument("--par-colour-scale", type=float, default=0.3,
                        help="PAR's colour scale, as config par_colour_scale (default 0.3: AFA's)")
    parser.add_argument("--par-resolution", type=float, default=0.5, choices=(0.5, 1.0),
                        help="PAR's resolution, as config par_resolution (default 0.5: AFA's)")
    parser.add_argument("--body-background", type=float, default=0.0, metavar="SCALE",
                        help="label the source's estimated body (radius times SCALE) background, as config "
                             "body_background (default 0: off)")
    parser.add_argument("--limit", type=int, default=None, help="positive frames (default: all)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default: 1)")
    parser.add_argument("--json", type=Path, default=None, help="write the results as JSON here")
    args = parser.parse_args(argv)
    for low, high in args.band:
        if not 0.0 <= low <= high <= 1.0:
            parser.error(f"--band needs 0 <= LOW <= HIGH <= 1, got {low} {high}")
    if args.json:
        check_writable(args.json, "--json")
    torch.set_num_threads(args.threads)
    if not args.par_colour_scale > 0:
        parser.error(f"--par-colour-scale must be > 0, got {args.par_colour_scale}")
    if args.body_background < 0:
        parser.error(f"--body-background must be >= 0 (0: off), got {args.body_background}")
    teacher = load_cam_model(args.teacher)
    if args.body_background and not teacher.method.cfg.roi:
        parser.error(f"--body-background labels the source body in the ROI crop; {args.teacher} reads whole frames")
    refined, truth = positive_maps(teacher, args.dataset, args.split, args.limit,
                                   par_colour_scale=args.par_colour_scale, par_resolution=args.par_resolution)
    body = None
    if args.body_background:
        bodies = positive_bodies(teacher, args.dataset, args.split, args.body_background, args.limit)
        body = false_liquid_report(refined, truth, bodies)
        print(f"without --body-background: {body['false_liquid_per_frame']:.1f} false liquid pixels a frame at 0.5, "
              f"{body['inside_body']:.1f} % of them inside the source body ({body['true_liquid_inside_body']:.1f} % "
              "of the true liquid is inside it); the bands below label the body background")
        refined = refined.masked_fill(bodies, 0.0)
    single = [band_report(refined, truth, t, t) for t in THRESHOLDS]
    bands = [band_report(refined, truth, low, high) for low, high in args.band]
    print(f"{args.teacher} on {args.split}: {len(truth)} positive frames, {int(truth.sum())} true liquid pixels")
    print(f"{'low':>5} {'high':>5} | {'liquid':>7} {'ignored':>7} {'as bg':>7} | {'precision':>9} {'IoU':>6}")
    for r in single + bands:
        print(f"{r['low']:5.2f} {r['high']:5.2f} | {r['liquid_recall']:7.1f} {r['liquid_ignored']:7.1f} "
              f"{r['liquid_as_background']:7.1f} | {r['precision']:9.1f} {r['liquid_iou']:6.1f}")
    results = {"teacher": str(args.teacher), "dataset": str(args.dataset), "split": args.split,
               "par_colour_scale": args.par_colour_scale, "par_resolution": args.par_resolution,
               "body_background": args.body_background, "false_liquid_without_body_background": body,
               "positives": len(truth), "thresholds": single, "bands": bands}
    if args.json:
        write_text_atomic(args.json, json.dumps(results, indent=2))
    return results


if __name__ == "__main__":
    main()
