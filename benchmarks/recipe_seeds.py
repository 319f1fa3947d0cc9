"""The spread of a recipe over its training seeds: each seed's model scored on every split, mean ± sample std.

    python -m benchmarks.recipe_seeds --recipe pourit --seeds 0 1 2 3 4 --json results/recipe_seeds.json
    python -m benchmarks.recipe_seeds --seeds 0 1 --data-for test_seen=data/pourit_test \\
        --data-for test_unseen=data/pourit_test --data-for novel_probe=data/probe_novel
    python -m benchmarks.recipe_seeds --runs runs/variant --seeds 0 1 --columns validation   # while choosing

A shipped checkpoint is one seed of its recipe, not the recipe's result: a researcher who runs ``pourit reproduce
pourit --seed S`` gets one draw. This scores the models ``pourit reproduce RECIPE --seed S`` made
(``RUNS/RECIPE_sS/model.pt``) with the segmentation benchmark's metric (docs/evaluation.md: the mIoU, and the
liquid IoU at σ = 0.5) on ``test_seen``, ``test_unseen``, ``validation`` and the ``novel_probe`` images (the
``test_unseen`` split of a dataset collected on the novel-probe scene, ``data/probe_novel``), and the shipped
checkpoint beside them on the same images. Each seed's training time is read from its stages' logs (the
wall-clock seconds each stage that seed trained ran for, warm-ups and the restart included): it depends on what
else the machine ran meanwhile, which the JSON cannot know — say so beside the table.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from benchmarks.machine import command_line, machine_description
from benchmarks.segmentation import data_roots, evaluate_split
from perception.io.output_files import check_writable, write_text_atomic
from perception.segmenter import LearnedSegmenter
from perception.training.recipes import RECORD_FILE

# the columns: (name, the split read from that column's dataset)
COLUMNS = (("test_seen", "test_seen"), ("test_unseen", "test_unseen"), ("validation", "validation"),
           ("novel_probe", "test_unseen"))
DEFAULT_DATA = {"test_seen": Path("data/pourit_sim"), "test_unseen": Path("data/pourit_sim"),
                "validation": Path("data/pourit_sim"), "novel_probe": Path("data/probe_novel")}


def score_model(checkpoint: Path, data: dict[str, Path], limit: int | None = None) -> dict:
    """``{column: {"mIoU", "liquid_iou"}}`` of one checkpoint (liquid IoU at σ = 0.5), for the columns ``data``
    names a dataset for."""
    seg = LearnedSegmenter(checkpoint)
    out = {}
    for column, split in COLUMNS:
        if column not in data:
            continue
        meter, _, _ = evaluate_split(seg, data[column], split, limit)
        rep = meter.report()
        out[column] = {"mIoU": rep["mIoU"], "liquid_iou": rep["sigma_0.5"]["liquid_iou"]}
    return out


def _stage_seconds(stage: Path) -> float:
    """Wall-clock seconds a stage's own iterations took, from its log's ``elapsed_s``.

    The clock starts again where a run resumed (the lines before are its saved state's), and a branch's log opens
    with its warm-up's lines (counted with the warm-up, not again here).
    """
    records = [json.loads(line) for line in (stage / "log.jsonl").read_text().splitlines() if line.strip()]
    segments: list[list[dict]] = []
    for rec in records:
        if not segments or rec["elapsed_s"] < segments[-1][-1]["elapsed_s"]:
            segments.append([])
        segments[-1].append(rec)
    record = stage / RECORD_FILE
    if record.is_file() and "init" in json.loads(record.read_text()).get("inputs", {}):
        segments = segments[1:]
    return sum(seg[-1]["elapsed_s"] for seg in segments)


def training_record(root: Path) -> dict:
    """The stages a seed's folder holds, the seconds each ran and the stage-1 seed its pick chose."""
    stages = {p.name: round(_stage_seconds(p), 1) for p in sorted(root.iterdir()) if (p / "log.jsonl").is_file()}
    picked = None
    if (root / "stage1" / "config.json").is_file():
        picked = json.loads((root / "stage1" / "config.json").read_text())["seed"]
    return {"stage_seconds": stages, "training_s": round(sum(stages.values()), 1), "stage1_seed": picked}


def summary(rows: list[dict]) -> dict:
    """Mean and sample standard deviation over the seeds, per column and metric."""
    out = {}
    for column in rows[0]["scores"]:
        out[column] = {}
        for metric in ("mIoU", "liquid_iou"):
            values = [r["scores"][column][metric] for r in rows]
            out[column][metric] = {"mean": statistics.fmean(values),
                                   "std": statistics.stdev(values) if len(values) > 1 else None}
    times = [r["training_s"] for r in rows]
    out["training_s"] = {"mean": statistics.fmean(times), "max": max(times)}
    return out


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--recipe", default="pourit", help="the recipe whose seeds are scored (default: pourit)")
    parser.add_argument("--seeds", type=int, nargs="+", required=True, help="the seeds `pourit reproduce` ran")
    parser.add_argument("--runs", type=Path, default=Path("runs"), help="pourit reproduce's --runs (default: runs)")
    parser.add_argument("--dataset", type=Path, default=None,
                        help="one dataset root for test_seen, test_unseen and validation (default: data/pourit_sim)")
    parser.add_argument("--data-for", action="append", default=[], metavar="COLUMN=ROOT",
                        help="the dataset root of one column (test_seen, test_unseen, validation, novel_probe: "
                             "the test_unseen split of ROOT; default data/probe_novel)")
    parser.add_argument("--columns", nargs="+", choices=[c for c, _ in COLUMNS], default=[c for c, _ in COLUMNS],
                        help="the columns to score (default: all; validation alone while a recipe is being chosen: "
                             "the test splits are scored once, after)")
    parser.add_argument("--limit", type=int, default=None, help="images per column (default: all)")
    parser.add_argument("--json", type=Path, default=None, help="write the results as JSON here")
    args = parser.parse_args(argv)
    try:
        data = data_roots(([f"{c}={args.dataset}" for c in ("test_seen", "test_unseen", "validation")]
                           if args.dataset is not None else []) + args.data_for, DEFAULT_DATA, key="COLUMN")
    except ValueError as exc:
        parser.error(str(exc))
    data = {c: root for c, root in data.items() if c in args.columns}
    if len(set(args.seeds)) != len(args.seeds):
        parser.error(f"--seeds lists a seed twice: {args.seeds}")
    roots = {s: args.runs / f"{args.recipe}_s{s}" for s in args.seeds}
    missing = [str(r / "model.pt") for r in roots.values() if not (r / "model.pt").is_file()]
    if missing:
        parser.error(f"no model for {', '.join(missing)}: run `pourit reproduce {args.recipe} --seed S` first")
    if args.json:
        check_writable(args.json, "--json")
    from perception.registry import shipped_checkpoint

    rows = []
    for seed, root in roots.items():
        rows.append({"seed": seed, **training_record(root), "scores": score_model(root / "model.pt", data, args.limit)})
        print(f"seed {seed}: " + ", ".join(f"{c} {v['mIoU']:.1f}" for c, v in rows[-1]["scores"].items()), flush=True)
    shipped = shipped_checkpoint(args.recipe)
    results = {"recipe": args.recipe, "machine": machine_description(),
               "command": command_line("benchmarks.recipe_seeds", argv),
               "data": {c: str(p) for c, p in data.items()}, "seeds": rows, "summary": summary(rows),
               "shipped": {"checkpoint": str(shipped), "scores": score_model(shipped, data, args.limit)}}
    from benchmarks.report import recipe_seeds_table

    md = recipe_seeds_table(results)
    print(md)
    if args.json:
        write_text_atomic(args.json, json.dumps(results, indent=2) + "\n")
    return results


if __name__ == "__main__":
    main()
