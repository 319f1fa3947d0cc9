"""Every table in the README and docs/, rendered from the JSON the benchmarks committed under ``results/``.

    python -m benchmarks.report           # re-render every table block in README.md and docs/*.md
    python -m benchmarks.report --check   # exit 1, naming each block, if any differs from what its JSON renders

A table lives in a Markdown file between two markers::

    <!-- table: pouring -->
    ...rendered here...
    <!-- /table -->

and its name says which JSON file and which renderer make it (:data:`TABLES`). The block ends with the machine
and the command that made the JSON, both read from the file, so no number in a table is typed by hand and none
goes stale unseen: ``tests/benchmarks/test_report.py`` runs the check in CI. The benchmarks print their tables
with the same renderers.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "results"
MARKER = re.compile(r"(<!-- table: (?P<name>[a-z0-9-]+) -->\n)(?P<body>.*?)(<!-- /table -->)", re.S)


def _label(key: str) -> str:
    from perception.registry import LABELS

    return LABELS.get(key, key)


def _provenance(data: dict) -> str:
    """The line under every table: where it was measured and the command that measured it."""
    command = data.get("command")
    return f"Machine: {data.get('machine', 'not recorded')}" + (f". Command: `{command}`" if command else "")


# ----------------------------------------------------------------------------------------------- segmentation


# rows of your own checkpoints (--checkpoint NAME=PATH) that the paper's tables name
SEGMENTATION_EXTRA_LABELS = {"no_pos": "PourIt! without L_pos (Tab. 4)", "no_neg": "PourIt! without L_neg (Tab. 4)",
                             "pourit_w1": "PourIt! with the paper's contrast weight 1",
                             "gated": "PourIt! gated at 0.5 (the shipped weights, read as before 2026-12-25)"}


def segmentation_table(results: dict) -> str:
    """Tab. 1: mIoU (%) per split, the liquid IoU at σ = 0.5, and the perception step's time."""
    splits = results["splits"]
    short = " / ".join(s.removeprefix("test_") for s in splits)
    lines = [
        f"| model | {' | '.join(splits)} | liquid IoU σ=0.5 ({short}) | perception step | on frames with liquid |",
        "|---|" + "---:|" * (len(splits) + 3),
    ]
    for key, row in results["rows"].items():
        cells = " | ".join(f"{row[sp]['mIoU']:.1f}" for sp in splits)
        liquid = " / ".join(f"{row[sp]['sigma_0.5']['liquid_iou']:.1f}" for sp in splits)
        speed = f"{row['perception_ms']:.0f} ms ({row['perception_hz']:.1f} Hz)"
        wet = row.get("perception_ms_liquid")
        wet_speed = f"{wet:.0f} ms ({1000 / wet:.1f} Hz)" if wet else "no liquid frame timed"
        label = SEGMENTATION_EXTRA_LABELS.get(key) or _label(key)
        lines.append(f"| {label} (`{key}`) | {cells} | {liquid} | {speed} | {wet_speed} |")
    return "\n".join(lines)


def _segmentation_block(data: dict) -> str:
    roots = data.get("data") or {split: data["dataset"] for split in data["splits"]}
    if len(set(roots.values())) == 1:
        where = f"dataset `{next(iter(roots.values()))}`"
    else:
        where = "datasets: " + ", ".join(f"{split} `{root}`" for split, root in roots.items())
    return (segmentation_table(data) + "\n\nmIoU (%): the mean over σ ∈ {0.5, 0.7} of the mean of background and "
            f"liquid IoU, one confusion matrix per split; {where}, {data['threads']} torch threads. "
            + _provenance(data))


# ----------------------------------------------------------------------------------------------- recipe seeds

def recipe_seeds_table(data: dict) -> str:
    """One row per training seed of a recipe (mIoU per column, liquid IoU, training time), then mean ± std and
    the shipped checkpoint on the same images; the columns are the ones the JSON names a dataset for."""
    cols = list(data["data"])
    short = " / ".join(c.removeprefix("test_") for c in cols)
    lines = [f"| seed | stage 1 from seed | {' | '.join(cols)} | liquid IoU σ=0.5 ({short}) | training |",
             "|---|---:|" + "---:|" * (len(cols) + 2)]

    def liquid(scores: dict) -> str:
        return " / ".join(f"{scores[c]['liquid_iou']:.1f}" for c in cols)

    for row in data["seeds"]:
        cells = " | ".join(f"{row['scores'][c]['mIoU']:.1f}" for c in cols)
        lines.append(f"| {row['seed']} | {row['stage1_seed']} | {cells} | {liquid(row['scores'])} | "
                     f"{row['training_s'] / 60:.0f} min |")
    summ = data["summary"]

    def spread(c: str, metric: str) -> str:
        m, sd = summ[c][metric]["mean"], summ[c][metric]["std"]
        return f"{m:.1f}" if sd is None else f"{m:.1f} ± {sd:.1f}"

    n = len(data["seeds"])
    lines.append(f"| mean ± std ({n} seed{'s' if n != 1 else ''}) | | {' | '.join(spread(c, 'mIoU') for c in cols)} | "
                 f"{' / '.join(spread(c, 'liquid_iou') for c in cols)} | {summ['training_s']['mean'] / 60:.0f} min |")
    shipped = data["shipped"]["scores"]
    cells = " | ".join(f"{shipped[c]['mIoU']:.1f}" for c in cols)
    lines.append(f"| shipped (`{Path(data['shipped']['checkpoint']).name}`) | | {cells} | {liquid(shipped)} | |")
    return "\n".join(lines)


def _recipe_seeds_block(data: dict) -> str:
    roots = ", ".join(f"{c} `{r}`" for c, r in data["data"].items())
    return (recipe_seeds_table(data) + f"\n\nmIoU (%) as in the segmentation table, of `pourit reproduce "
            f"{data['recipe']} --seed S` for each seed; std: the sample standard deviation over the seeds; "
            f"novel_probe: the `test_unseen` split of the novel-probe dataset. Datasets: {roots}. Training: the "
            "wall-clock time of the stages each seed trained (both warm-ups included), from their logs. "
            + _provenance(data))


# ----------------------------------------------------------------------------------------------- pouring


def _pouring_block(data: dict) -> str:
    from benchmarks.pouring_success import success_table

    motions = data.get("motions") or list(next(iter(data["table"].values())))
    seed, n = data["seed"], data["episodes"]
    return (success_table(data["table"], motions) +
            f"\n\nSuccess rate % [95 % Wilson interval], {n} episodes a cell (seeds {seed}–{seed + n - 1}, the same "
            f"for every row), scene `{data.get('scene', 'seen')}`. " + _provenance(data))


def _pouring_failures_block(data: dict) -> str:
    from benchmarks.pouring_success import failure_table

    motions = data.get("motions") or list(next(iter(data["table"].values())))
    return failure_table(data["table"], motions) + "\n\nFrom the same run as the success table. " + _provenance(data)


def _pouring_paired_block(data: dict) -> str:
    from benchmarks.pouring_success import paired_table

    if "paired" not in data:
        raise ValueError("it has no paired comparisons: re-run the table with this version")
    return (paired_table(data["paired"]) + "\n\nDifference in success rate, points, over all motions (the same seeds "
            "for both rows), with its 95 % interval (Newcombe's method 10 for paired data) and McNemar's exact "
            "p-value; **bold**: significant at 5 %. Per motion in the JSON. From the same run as the success table. "
            + _provenance(data))


# ----------------------------------------------------------------------------------------------- loop frames


def _pct(v: float | None) -> str:
    return "—" if v is None else f"{100 * v:.1f}"


def loop_frames_table(data: dict) -> str:
    """Per scene and model: false streams, far confident readings, coverage, mIoU; glass / opaque sources apart."""
    lines = ["| scene | model | false-stream % (glass / opaque) | before onset / after pour % | "
             "confident > 2 cm % (glass / opaque) | coverage % | median error (mm) | mIoU | frames (dry / wet) |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for scene, rows in data["scenes"].items():
        for key, row in rows.items():
            a, g, o = row["all"], row.get("glass") or {}, row.get("opaque") or {}
            med = "—" if a["median_error_m"] is None else f"{1000 * a['median_error_m']:.0f}"
            lines.append(
                f"| {scene} | {_label(key)} (`{key}`) | {_pct(a['false_stream_rate'])} "
                f"({_pct(g.get('false_stream_rate'))} / {_pct(o.get('false_stream_rate'))}) | "
                f"{_pct(a.get('false_stream_rate_before_onset'))} / {_pct(a.get('false_stream_rate_after_pour'))} | "
                f"{_pct(a['far_rate'])} ({_pct(g.get('far_rate'))} / {_pct(o.get('far_rate'))}) | "
                f"{_pct(a['coverage'])} | {med} | {a['mIoU']:.1f} | {a['dry_frames']} / {a['wet_frames']} |")
    return "\n".join(lines)


def loop_reliability_table(data: dict) -> str:
    """The confident readings by confidence bin: the share more than 2 cm off (and how many readings)."""
    first = next(iter(next(iter(data["scenes"].values())).values()))
    bins = [r["bin"] for r in first["all"]["reliability"]]
    lines = ["| scene | model | " + " | ".join(f"{lo:.1f}–{hi:.1f}" for lo, hi in bins) + " |",
             "|---|---|" + "---:|" * len(bins)]
    for scene, rows in data["scenes"].items():
        for key, row in rows.items():
            cells = [f"{_pct(r['far_rate'])} ({r['readings']})" for r in row["all"]["reliability"]]
            lines.append(f"| {scene} | `{key}` | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _loop_frames_block(data: dict) -> str:
    return (loop_frames_table(data) + f"\n\nEvery control step of {data['pours']} pose-only pours a scene (seeds "
            f"{data['seed']}–{data['seed'] + data['pours'] - 1}, the motions in turn); a reading is confident at "
            f"`distance_confidence` ≥ {data['confident']}. False stream: a confident reading with no liquid in "
            "flight; > 2 cm: of the confident readings with a true crossing, those more than 2 cm from it (both "
            "from the estimated mouth); coverage: confident readings while liquid flies. " + _provenance(data))


def _loop_reliability_block(data: dict) -> str:
    return (loop_reliability_table(data) + "\n\nPer confidence bin: % of the confident readings more than 2 cm "
            "from the true crossing (readings in the bin). From the same run as the loop-frame table. "
            + _provenance(data))


# ----------------------------------------------------------------------------------------------- speed, 3D


SIM_SPEED_LABELS = {
    "physics": "(a) physics only",
    "physics+render": "(b) physics + rendering",
    "full_oracle": "(c) full loop, oracle masks",
    "full_pourit": "(d) full loop, the shipped PourIt! (`pourit`)",
}


def sim_speed_table(data: dict) -> str:
    lines = ["| loop | sim s | wall s | × real time | target | met |", "|---|---:|---:|---:|---:|:---:|"]
    for r in data["rows"]:
        lines.append(f"| {SIM_SPEED_LABELS.get(r['mode'], r['mode'])} | {r['sim_seconds']:.1f} | "
                     f"{r['wall_seconds']:.1f} | {r['realtime_factor']:.1f} | ≥ {r['target']:.0f} | "
                     f"{'yes' if r['meets_target'] else 'no'} |")
    return "\n".join(lines)


def _sim_speed_block(data: dict) -> str:
    return (sim_speed_table(data) + f"\n\n{data['episodes']} pose-only episodes a loop (seeds {data['seed']}–"
            f"{data['seed'] + data['episodes'] - 1}), motion `{data['motion']}`, scene `{data['scene']}`. "
            + _provenance(data))


RECONSTRUCTION_LABELS = {
    "gt_mask_true_pose": "(a) ground-truth mask + true pose",
    "gt_mask_stub_pose": "(b) ground-truth mask + pose-stub pose",
    "pourit_mask_stub_pose": "(c) shipped PourIt! mask (`pourit`) + pose-stub pose",
}


def reconstruction_table(rows: list[dict]) -> str:
    lines = ["| row | stream point error median / p90 (mm) | distance error median (mm) | frames |",
             "|---|---:|---:|---:|"]
    for r in rows:
        label = RECONSTRUCTION_LABELS.get(r["row"], r["row"])
        if "status" in r:
            lines.append(f"| {label} | {r['status']} | | |")
        else:
            lines.append(f"| {label} | {r['point_median_mm']:.1f} / {r['point_p90_mm']:.1f} | "
                         f"{r['distance_median_mm']:.1f} | {r['distance_frames']} |")
    return "\n".join(lines)


def _reconstruction_block(data: dict) -> str:
    return (reconstruction_table(data["rows"]) + f"\n\n{data['episodes']} pose-only pours (seeds {data['seed']}–"
            f"{data['seed'] + data['episodes'] - 1}, the three motions in turn). " + _provenance(data))


# ----------------------------------------------------------------------------------------------- the tables


@dataclass(frozen=True)
class TableSpec:
    json: str  # under results/
    render: Callable[[dict], str]


TABLES: dict[str, TableSpec] = {
    "segmentation": TableSpec("segmentation.json", _segmentation_block),
    "segmentation-novel": TableSpec("segmentation_novel.json", _segmentation_block),
    "segmentation-gate": TableSpec("segmentation_gate.json", _segmentation_block),
    "recipe-seeds": TableSpec("recipe_seeds.json", _recipe_seeds_block),
    "pouring": TableSpec("pouring_success.json", _pouring_block),
    "pouring-failures": TableSpec("pouring_success.json", _pouring_failures_block),
    "pouring-paired": TableSpec("pouring_success.json", _pouring_paired_block),
    "wrong-perception": TableSpec("wrong_perception.json", lambda d: _wrong_perception_block(d)),
    "sim-speed": TableSpec("sim_speed.json", _sim_speed_block),
    "loop-frames": TableSpec("loop_frames.json", _loop_frames_block),
    "loop-reliability": TableSpec("loop_frames.json", _loop_reliability_block),
    "reconstruction": TableSpec("reconstruction.json", _reconstruction_block),
}


def _add_pouring_tables(stem: str, json_name: str) -> None:
    """One pouring run's three tables (success, failures, paired), all rendered from its JSON."""
    TABLES[stem] = TableSpec(json_name, _pouring_block)
    TABLES[stem + "-failures"] = TableSpec(json_name, _pouring_failures_block)
    TABLES[stem + "-paired"] = TableSpec(json_name, _pouring_paired_block)


# Tab. 3 on each test scene with seeds no earlier table used: one JSON per scene
SCENE_TABLES = ("seen", "unseen", "novel_probe", "narrow")
for _scene in SCENE_TABLES:
    _add_pouring_tables("pouring-" + _scene.replace("_", "-"), f"pouring_{_scene}.json")

# the same rows measured again, code unchanged, on seeds no table had used: the JSON names its first seed
RESEEDED_TABLES = (("seen", 700), ("unseen", 700), ("novel_probe", 700))
for _scene, _seed in RESEEDED_TABLES:
    _add_pouring_tables(f"pouring-{_scene.replace('_', '-')}-{_seed}", f"pouring_{_scene}_{_seed}.json")
# history: the four scenes' success tables of earlier controllers, each named by its first seed
EARLIER_TABLES = (
    ("seen", 300), ("unseen", 300), ("novel_probe", 300), ("narrow", 400),  # before the flow-indexed landing
    ("seen", 1200), ("unseen", 1200), ("novel_probe", 1200), ("narrow", 1200),  # before the lower pre-tilt
    ("seen", 1300), ("unseen", 1300), ("novel_probe", 1300), ("narrow", 1300),  # before the continuous cling path
    ("seen", 1400), ("unseen", 1400), ("novel_probe", 1400), ("narrow", 1400),  # before the target's mouth
    ("seen", 1500), ("unseen", 1500), ("novel_probe", 1500), ("narrow", 1500),  # before a miss held the tilt
    ("seen", 1600), ("unseen", 1600), ("novel_probe", 1600), ("narrow", 1600),  # before PourIt! was read ungated
    ("seen", 1700), ("unseen", 1700), ("novel_probe", 1700), ("narrow", 1700),  # before the source-body test
    ("seen", 1800), ("unseen", 1800), ("novel_probe", 1800), ("narrow", 1800),  # before the dry count decayed
)
for _scene, _seed in EARLIER_TABLES:
    TABLES[f"pouring-{_scene.replace('_', '-')}-{_seed}"] = TableSpec(f"pouring_{_scene}_{_seed}.json", _pouring_block)
TABLES["loop-frames-800"] = TableSpec("loop_frames_800.json", _loop_frames_block)
TABLES["loop-reliability-800"] = TableSpec("loop_frames_800.json", _loop_reliability_block)
TABLES["loop-frames-900"] = TableSpec("loop_frames_900.json", _loop_frames_block)  # PourIt! ungated, new seeds
TABLES["loop-reliability-900"] = TableSpec("loop_frames_900.json", _loop_reliability_block)
TABLES["loop-frames-1000"] = TableSpec("loop_frames_1000.json", _loop_frames_block)  # with the source-body test
TABLES["loop-reliability-1000"] = TableSpec("loop_frames_1000.json", _loop_reliability_block)
TABLES["loop-frames-600-gated"] = TableSpec("loop_frames_600_gated.json", _loop_frames_block)  # before read ungated
TABLES["loop-reliability-600-gated"] = TableSpec("loop_frames_600_gated.json", _loop_reliability_block)


def _wrong_perception_block(data: dict) -> str:
    from benchmarks.wrong_perception import markdown

    n, seed = data["episodes"], data["seed"]
    return (markdown(data) + f"\n\nSuccess rate %, {n} episodes a motion (seeds {seed}–{seed + n - 1}, the same for "
            f"both rows), scene `{data['scene']}`; the difference is paired over all motions (Newcombe's interval, "
            "McNemar's exact p). " + _provenance(data))


def documents(root: Path = ROOT) -> list[Path]:
    """The Markdown files whose tables are rendered: the README and every page of docs/."""
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


def render(name: str, results: Path = RESULTS) -> str:
    """Table ``name`` as Markdown, from its JSON file (a ValueError naming a missing or corrupt file)."""
    if name not in TABLES:
        raise ValueError(f"unknown table {name!r}; expected one of {', '.join(TABLES)}")
    path = results / TABLES[name].json
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"table {name!r} needs {path}, which is missing: run the command in its block") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"table {name!r}: {path} is not valid JSON ({exc})") from None
    try:
        return TABLES[name].render(data)
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"table {name!r}: {path} lacks what the table needs ({exc!r})") from None


def rendered(text: str, where: str, results: Path = RESULTS) -> str:
    """``text`` with every table block replaced by what its JSON renders."""

    def block(m: re.Match) -> str:
        try:
            body = render(m["name"], results)
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None
        return f"{m[1]}{body}\n{m[4]}"

    return MARKER.sub(block, text)


def stale_blocks(paths: list[Path], results: Path = RESULTS, root: Path = ROOT) -> list[str]:
    """``FILE: table NAME`` for every block that differs from what its JSON renders."""
    stale = []
    for path in paths:
        text = path.read_text()
        fresh = rendered(text, str(path), results)
        old = {m["name"]: m["body"] for m in MARKER.finditer(text)}
        new = {m["name"]: m["body"] for m in MARKER.finditer(fresh)}
        where = path.relative_to(root) if path.is_relative_to(root) else path
        stale += [f"{where}: table {name}" for name in old if old[name] != new[name]]
    return stale


def main(argv: list[str] | None = None, root: Path = ROOT) -> int:
    """Render (or with ``--check`` verify) the tables of ``root``'s README and docs from ``root/results``."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--check", action="store_true", help="change nothing; exit 1 if a table is out of date")
    args = parser.parse_args(argv)
    paths, results = documents(root), root / "results"
    try:
        if args.check:
            stale = stale_blocks(paths, results, root)
            for line in stale:
                print(f"out of date: {line} (python -m benchmarks.report re-renders it)", file=sys.stderr)
            return 1 if stale else 0
        for path in paths:
            text = path.read_text()
            fresh = rendered(text, str(path), results)
            if fresh != text:
                path.write_text(fresh)
                print(f"rendered {path.relative_to(root)}")
    except ValueError as exc:
        print(f"benchmarks.report: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
