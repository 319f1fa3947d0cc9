"""Closed-loop pouring success: the paper's Tab. 3 in simulation.

    python -m benchmarks.pouring_success --episodes 50 --workers 2 --json results/pouring_success.json

Rows are methods — the open-loop pose-only pourer (``pose-only``) and the visual
servo fed by each perception model of :data:`perception.registry.MODELS`, by its
key (``pourit``, ``afa-mitb0``, ``oracle``, ``true-distance``: the control upper
bound, …) — and columns the three target motions (Static, Dym.(L), Dym.(R));
``--scene`` is the asset set the episodes are drawn from. Each cell runs the same seeded episodes (seeds S..S+N-1: the
same containers, liquids and target paths for every method), and reports the
success rate with its 95 % Wilson interval; the table also gives the mean
spilled fraction and the poured amount. Success is the env's contract
(``pourit_gym.task.is_success``: ≥ 90 % of the requested amount in the target
and ≤ 3 % of the liquid spilled). Writes the table as JSON and Markdown and
every episode as JSON lines (``--episodes-out``). The paper's real-robot
figures (15 attempts per cell) are printed for reference.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmarks.machine import command_line, machine_description
from perception.io.output_files import check_writable, write_text_atomic
from perception.registry import MODELS, check_key, models_in
from policies.evaluate import Cell, evaluate_cells, summarise, to_records
from policies.failure import CAUSES
from policies.statistics import paired_comparison
from pourit_gym.registration import ENV_ID_BY_MOTION, MOTION_LABELS

MOTIONS = ENV_ID_BY_MOTION  # columns: target motion -> env id
POSE_ONLY = "pose-only"


@dataclass(frozen=True)
class Method:
    """A row: a policy and the perception that feeds it."""

    policy: str
    perception: str
    label: str


def table_rows() -> dict[str, Method]:
    """Every row the table can have, read from the registry now: the open-loop pose-only pourer, then the visual
    servo fed by each perception model (a registered model is a row at once)."""
    rows = {POSE_ONLY: Method(POSE_ONLY, "none", "Pose only (SAR-Net style)")}
    rows.update({key: Method("servo", key, model.label) for key, model in MODELS.items() if key != "none"})
    return rows


METHODS: dict[str, Method] = table_rows()
# the table's default rows: pose only, then the models whose registry entry names the pouring table
DEFAULT_METHODS: tuple[str, ...] = (POSE_ONLY, *models_in("pouring"))
# the paper's Tab. 3 (real robot, 15 attempts per cell), % (Static, Dym.(L), Dym.(R))
PAPER = {POSE_ONLY: (66.7, 53.3, 40.0), "afa-mitb0": (60.0, 46.7, 33.3), "pourit": (93.3, 73.3, 60.0)}


def parse_settings(items: list[str], flag: str) -> dict:
    """``["key=value", ...]`` -> ``{key: value}``, each value read as JSON (``0.5``, ``true``, ``"text"``); a
    bare word that is not JSON is kept as a string. A ValueError names an item without ``=`` or a repeated key."""
    out: dict = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ValueError(f"{flag} takes KEY=VALUE items, got {item!r}")
        if key in out:
            raise ValueError(f"{flag} sets {key!r} twice")
        try:
            out[key] = json.loads(text)
        except json.JSONDecodeError:
            out[key] = text
    return out


def check_methods(methods: list[str]) -> None:
    """A ValueError naming the first unknown row (or a renamed key's replacement)."""
    for m in methods:
        check_key(m, METHODS, "method")


def run_table(
    methods: list[str],
    motions: list[str],
    episodes: int,
    seed: int = 0,
    workers: int = 2,
    env_kwargs: dict | None = None,
    progress: Callable[[int], None] | None = None,
    threads: int | None = None,
    backend: str = "process",
    address: str | None = None,
    pourer_config: dict | None = None,
) -> tuple[dict, list[dict]]:
    """Summaries ``{method: {motion: summary}}`` and every episode's record (with method and motion).

    Every cell's episodes go to one pool of ``workers`` processes (:func:`policies.evaluate.evaluate_cells`: a
    worker builds an env per cell and loads each perception model once, for all the cells it serves); the
    records are those of each cell evaluated alone, in the table's order, whatever the number of workers.
    ``env_kwargs``: passed to every env (``{"scene": ...}`` for another asset set). ``backend``/``address``: as
    :func:`policies.evaluate.evaluate`'s; on Ray, every cell runs in one session. ``pourer_config``:
    :class:`~policies.scripted.PourerConfig` settings replacing the defaults of every row's pourer (the pose-only
    pourer's and the servo's).
    """
    check_methods(methods)
    for s in motions:
        check_key(s, MOTIONS, "motion")
    cells = [(m, s) for m in methods for s in motions]
    results = evaluate_cells([Cell(MOTIONS[s], METHODS[m].policy, episodes, seed, METHODS[m].perception, env_kwargs,
                                   pourer_config) for m, s in cells],
                             workers=workers, progress=progress, threads=threads, backend=backend, address=address)
    table: dict[str, dict] = {m: {} for m in methods}
    records: list[dict] = []
    for (m, s), res in zip(cells, results):
        table[m][s] = summarise(res)
        records += [{"method": m, "motion": s, **r} for r in to_records(res)]
    return table, records


def _rate(s: dict) -> str:
    return f"{100 * s['success_rate']:.1f} [{100 * s['ci_low']:.0f}–{100 * s['ci_high']:.0f}]"


def success_table(table: dict, motions: list[str]) -> str:
    """The success rates with their Wilson intervals, the mean spill and the mean in the target, a row per method."""
    lines = [
        "| method | " + " | ".join(MOTION_LABELS[s] for s in motions) + " | mean spill % | mean in target % |",
        "|---|" + "---:|" * len(motions) + "---:|---:|",
    ]
    for m, row in table.items():
        spill = 100 * np.mean([row[s]["mean_spilled"] for s in motions])
        poured = 100 * np.mean([row[s]["mean_in_target"] for s in motions])
        lines.append(f"| {METHODS[m].label} (`{m}`) | " + " | ".join(_rate(row[s]) for s in motions)
                     + f" | {spill:.1f} | {poured:.1f} |")
    return "\n".join(lines)


def failure_table(table: dict, motions: list[str]) -> str:
    """Failed episodes by cause (policies/failure.py), summed over the motions, a row per method."""
    lines = ["| method | " + " | ".join(CAUSES) + " |", "|---|" + "---:|" * len(CAUSES)]
    for m, row in table.items():
        counts = {c: sum(row[s].get("failures", {}).get(c, 0) for s in motions) for c in CAUSES}
        lines.append(f"| {METHODS[m].label} (`{m}`) | " + " | ".join(str(counts[c]) for c in CAUSES) + " |")
    return "\n".join(lines)


def markdown(table: dict, motions: list[str], episodes: int, seed: int, paper: bool = True) -> str:
    lines = [
        f"Pouring success rate, % [95 % Wilson interval], {episodes} episodes per cell (seeds {seed}–"
        f"{seed + episodes - 1})",
        "",
        success_table(table, motions),
        "",
        "Failures by cause (episodes, all motions; policies/failure.py):",
        "",
        failure_table(table, motions),
    ]
    with_paper = [m for m in table if m in PAPER]
    if paper and with_paper and set(motions) == set(MOTIONS):
        lines += ["", "Paper (real robot, 15 attempts per cell): "
                  + "; ".join(f"{METHODS[m].label} " + " / ".join(f"{v:.1f}" for v in PAPER[m])
                              for m in with_paper)]
    return "\n".join(lines)


REFERENCES = (POSE_ONLY, "oracle")  # every row is compared with these, episode by episode


def paired_comparisons(records: list[dict], references: tuple[str, ...] = REFERENCES) -> dict:
    """``{row: {reference: {motion: comparison, "all": comparison}}}`` from the episode records of one table.

    A comparison (:func:`policies.statistics.paired_comparison`) pairs the row's and the reference's episodes of
    the same seed and motion; ``"all"`` pools the motions. References not in the table are skipped.
    """
    outcome: dict[tuple[str, str, int], bool] = {(r["method"], r["motion"], r["seed"]): bool(r["success"])
                                                 for r in records}
    methods = list(dict.fromkeys(r["method"] for r in records))
    motions = list(dict.fromkeys(r["motion"] for r in records))
    out: dict = {}
    for m in methods:
        out[m] = {}
        for ref in (r for r in references if r in methods and r != m):
            cells, pooled_row, pooled_ref = {}, [], []
            for motion in motions:
                keys = sorted(k for k in outcome if k[0] == m and k[1] == motion)
                row = [outcome[k] for k in keys]
                paired = [outcome[(ref, motion, k[2])] for k in keys]
                cells[motion] = paired_comparison(row, paired).to_dict()
                pooled_row += row
                pooled_ref += paired
            out[m][ref] = {**cells, "all": paired_comparison(pooled_row, pooled_ref).to_dict()}
    return out


def _difference(c: dict) -> str:
    mark = "**" if c["significant"] else ""
    return (f"{mark}{100 * c['difference']:+.1f}{mark} [{100 * c['ci_low']:+.0f}, {100 * c['ci_high']:+.0f}], "
            f"p = {c['p_value']:.2g}")


def paired_table(paired: dict) -> str:
    """Every row against each reference over all motions: the difference in success rate (points) with its paired
    95 % interval and McNemar's exact p (bold: significant at 5 %)."""
    references = [r for r in REFERENCES if any(r in v for v in paired.values())]
    lines = ["| method | " + " | ".join(f"vs {METHODS[r].label} (`{r}`)" for r in references) + " |",
             "|---|" + "---:|" * len(references)]
    for m, against in paired.items():
        cells = [_difference(against[r]["all"]) if r in against else "—" for r in references]
        lines.append(f"| {METHODS[m].label} (`{m}`) | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _machines(runs: list[dict]) -> str | None:
    """The machine of merged runs: one name, or each machine with the rows it ran where they differ (a row re-run
    later on another machine must not be credited to the first one's)."""
    names = [r.get("machine") for r in runs]
    if len(set(names)) == 1:
        return names[0]
    rows: dict = {}
    for name, r in zip(names, runs):
        rows.setdefault(name or "unknown machine", []).extend(r["table"])
    return "; ".join(f"{name} ({', '.join(keys)})" for name, keys in rows.items())


def merge(paths: list[Path], out: Path | None = None, episode_paths: list[Path] | None = None,
          episodes_out: Path | None = None) -> dict:
    """One table from several runs' JSON (e.g. one method per run); they must share episodes, seed, scene and
    camera rate. With ``episode_paths`` (the runs' ``--episodes-out`` files) the paired comparisons are computed over
    every row of the merged table, and ``episodes_out`` gets the records together."""
    runs = [json.loads(Path(p).read_text()) for p in paths]
    keys = {(r["episodes"], r["seed"], r.get("scene", "seen"), r.get("perception_hz"),
             json.dumps(r.get("pourer_config") or {}, sort_keys=True)) for r in runs}
    if len(keys) != 1:
        raise ValueError(f"runs differ in (episodes, seed, scene, perception_hz, pourer_config): "
                         f"{sorted(keys, key=str)}; only like runs can be merged")
    table: dict = {}
    for r in runs:
        overlap = set(table) & set(r["table"])
        if overlap:
            raise ValueError(f"rows {sorted(overlap)} are in more than one run; merge each row once")
        table.update(r["table"])
    table = {m: table[m] for m in sorted(table, key=list(METHODS).index)}  # the rows in the usual order
    episodes, seed, scene, perception_hz, settings = keys.pop()
    pourer_config = json.loads(settings)
    motions = [s for s in MOTIONS if all(s in row for row in table.values())]
    records = [json.loads(line) for p in episode_paths or [] for line in Path(p).read_text().splitlines() if line]
    if episode_paths:
        counted = {m: sum(1 for r in records if r["method"] == m) for m in table}
        short = {m: n for m, n in counted.items() if n != episodes * len(motions)}
        if short or {r["method"] for r in records} - set(table):
            raise ValueError(f"the episode files do not hold the merged rows' episodes ({episodes} a cell): "
                             f"{short or sorted({r['method'] for r in records} - set(table))}")
    paired = paired_comparisons(records) if records else {}
    paired = {m: paired[m] for m in table if m in paired}  # the table's order
    elapsed = sum(r.get("elapsed_s", 0.0) for r in runs)
    md = markdown(table, motions, episodes, seed)
    if any(paired.values()):
        md += "\n\nPaired differences (points, all motions) [95 % interval], McNemar's exact p:\n\n"
        md += paired_table(paired)
    md += f"\n\n{elapsed / 60:.1f} min in all ({len(runs)} runs) on {platform.machine()}"
    print(md)
    command = "python -m benchmarks.pouring_success --merge " + " ".join(str(p) for p in paths)
    if episode_paths:
        command += " --merge-episodes " + " ".join(str(p) for p in episode_paths)
    if out:
        command += f" --json {out}"
    if episodes_out:
        command += f" --episodes-out {episodes_out}"
    merged = {"episodes": episodes, "seed": seed, "scene": scene, "motions": motions, "perception_hz": perception_hz,
              "elapsed_s": elapsed, "machine": _machines(runs), "workers": runs[0].get("workers"),
              "command": "; ".join([*(r["command"] for r in runs), command]), "table": table}
    if paired:
        merged["paired"] = paired
    if pourer_config:
        merged["pourer_config"] = pourer_config
    if out:
        write_text_atomic(out, json.dumps(merged, indent=2))
        write_text_atomic(out.with_suffix(".md"), md + "\n")
    if episodes_out and records:
        write_text_atomic(episodes_out, "".join(json.dumps(r) + "\n" for r in records))
    return merged


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=50, help="episodes per cell")
    parser.add_argument("--seed", type=int, default=0, help="first episode seed")
    parser.add_argument("--methods", nargs="+", default=list(DEFAULT_METHODS),
                        help=f"rows: {', '.join(METHODS)} (default: {' '.join(DEFAULT_METHODS)})")
    parser.add_argument("--motions", nargs="+", default=list(MOTIONS), choices=list(MOTIONS),
                        help="columns: the target's motion")
    parser.add_argument("--scene", default="seen", metavar="NAME_OR_FILE",
                        help="the asset set episodes are drawn from: a shipped scene's name (seen, unseen, "
                             "validation, novel_probe — tune on validation with seeds of its own, e.g. --seed 1000) "
                             "or a JSON scene file")
    parser.add_argument("--perception-hz", type=float, default=None, metavar="HZ",
                        help="the camera's rate (default: the control rate, a frame every step; 5 halves the cost "
                             "of a row that reads images and slows the servo's corrections)")
    parser.add_argument("--pourer-config", nargs="+", default=None, metavar="KEY=VALUE",
                        help="PourerConfig settings replacing the defaults of every row's pourer, VALUE as JSON "
                             "(e.g. bias_gain=0.5 onset_tilt_back=false): an A/B run of a controller setting; "
                             "choose settings on validation scenes only")
    parser.add_argument("--workers", type=int, default=2, help="worker processes (one simulator each)")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch threads per worker for learned perception (default: cores / workers)")
    parser.add_argument("--json", type=Path, default=None, help="write the table as JSON (and .md beside it)")
    parser.add_argument("--episodes-out", type=Path, default=None, help="every episode as JSON lines")
    parser.add_argument("--merge", type=Path, nargs="+", default=None, metavar="JSON",
                        help="combine tables written by earlier runs (same episodes and seed) instead of running")
    parser.add_argument("--merge-episodes", type=Path, nargs="+", default=None, metavar="JSONL",
                        help="with --merge: the runs' --episodes-out files, for the paired comparisons of every "
                             "merged row (and --episodes-out writes them together)")
    args = parser.parse_args(argv)
    if args.merge_episodes and not args.merge:
        parser.error("--merge-episodes goes with --merge")
    if args.merge:
        try:
            return merge(args.merge, args.json, args.merge_episodes, args.episodes_out)
        except ValueError as exc:
            parser.error(str(exc))
    from pourit_gym.scene_config import resolve_scene

    try:  # every argument checked before the progress bar: a mistake is the one line, not a 0 % bar and a traceback
        for flag, value, least in (("--episodes", args.episodes, 1), ("--workers", args.workers, 1),
                                   ("--seed", args.seed, 0), ("--threads", args.threads, 1)):
            if value is not None and value < least:
                raise ValueError(f"{flag} must be >= {least}, got {value}")
        check_methods(args.methods)
        pourer_config = parse_settings(args.pourer_config or [], "--pourer-config")
        if pourer_config:
            from policies.evaluate import pourer_config as checked_config

            checked_config(overrides=pourer_config)  # an unknown or bad setting fails now, not in every worker
        resolve_scene(args.scene)  # a bad file fails now, not in every worker
        if args.perception_hz is not None:
            from pourit_gym.control import DEFAULT_CONTROL_HZ, perception_period

            perception_period(DEFAULT_CONTROL_HZ, args.perception_hz)
    except ValueError as exc:
        parser.error(str(exc))
    env_kwargs = {"scene": args.scene} if args.scene != "seen" else {}
    if args.perception_hz is not None:
        env_kwargs["perception_hz"] = args.perception_hz
    env_kwargs = env_kwargs or None
    try:  # an unwritable output fails now, not after the table has run
        for flag, path in (("--json", args.json), ("--episodes-out", args.episodes_out)):
            if path is not None:
                check_writable(path, flag)
    except ValueError as exc:
        parser.error(str(exc))
    from tqdm import tqdm

    t0 = time.perf_counter()
    total = len(args.methods) * len(args.motions) * args.episodes
    with tqdm(total=total, desc="pouring", unit="ep", dynamic_ncols=True) as bar:
        table, records = run_table(args.methods, args.motions, args.episodes, args.seed, args.workers,
                                   env_kwargs=env_kwargs, progress=bar.update, threads=args.threads,
                                   pourer_config=pourer_config or None)
    elapsed = time.perf_counter() - t0
    paired = paired_comparisons(records)
    md = markdown(table, args.motions, args.episodes, args.seed)
    if any(paired.values()):
        md += "\n\nPaired differences (points, all motions) [95 % interval], McNemar's exact p:\n\n"
        md += paired_table(paired)
    md += f"\n\nscene: {args.scene}"
    if args.perception_hz is not None:
        md += f", camera at {args.perception_hz:g} Hz"
    if pourer_config:
        md += ", pourer settings " + ", ".join(f"{k}={json.dumps(v)}" for k, v in pourer_config.items())
    md += f"\n\n{elapsed / 60:.1f} min on {platform.machine()} ({platform.processor() or platform.platform()}), " \
          f"{args.workers} worker(s)"
    print(md)
    out = {"episodes": args.episodes, "seed": args.seed, "scene": args.scene, "motions": args.motions,
           "perception_hz": args.perception_hz,  # None: the control rate
           "elapsed_s": elapsed, "workers": args.workers, "machine": machine_description(),
           "command": command_line("benchmarks.pouring_success", argv),
           "table": table, "paired": paired}
    if pourer_config:
        out["pourer_config"] = pourer_config
    if args.json:
        write_text_atomic(args.json, json.dumps(out, indent=2))
        write_text_atomic(args.json.with_suffix(".md"), md + "\n")
    if args.episodes_out:
        write_text_atomic(args.episodes_out, "".join(json.dumps(r) + "\n" for r in records))
    return out


if __name__ == "__main__":
    main()
