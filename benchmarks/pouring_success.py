"""Closed-loop pouring success: the paper's Tab. 3 in simulation.

    python -m benchmarks.pouring_success --episodes 30 --workers 2 --json results/pouring_success.json

Rows are methods — the open-loop pose-only pourer and the visual servo fed by
each perception (AFA-style, PourIt!, plain CAM, optical flow, the fully
supervised model, the oracle's ground-truth mask, and the perception-free true
distance: the control upper bound) — and columns the three target motions (Static,
Dym.(L), Dym.(R)). Each cell runs the same seeded episodes (seeds S..S+N-1: the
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
import contextlib
import json
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from perception.output_files import check_writable, write_text_atomic
from policies.evaluate import evaluate, summarise, to_records
from policies.failure import CAUSES
from pourit_gym.registration import ENV_ID_BY_MOTION, MOTION_LABELS

SCENES = ENV_ID_BY_MOTION  # columns: target motion -> env id


@dataclass(frozen=True)
class Method:
    policy: str
    perception: str
    label: str
    paper: tuple[float, float, float] | None = None  # the paper's Tab. 3, % (Static, Dym.(L), Dym.(R))


METHODS: dict[str, Method] = {
    "pose_only": Method("pose_only", "none", "Pose only (SAR-Net style)", (66.7, 53.3, 40.0)),
    "afa": Method("servo", "afa", "AFA-style feedback (MiT-B0)", (60.0, 46.7, 33.3)),
    "pourit_paper": Method("servo", "pourit", "PourIt! paper recipe feedback (MiT-B0, one stage)"),
    "pourit": Method("servo", "pourit_st", "PourIt! feedback (CNN, CAM + contrast, then stage 2)", (93.3, 73.3, 60.0)),
    "cam": Method("servo", "cam_st", "CAM + stage 2 feedback (CNN)"),
    "cam_mit": Method("servo", "cam", "Plain-CAM feedback (MiT-B0, one stage)"),
    "flow": Method("servo", "flow", "Optical-flow feedback"),
    "supervised": Method("servo", "supervised_cnn", "Fully supervised mask feedback (CNN)"),
    "supervised_mit": Method("servo", "supervised", "Fully supervised mask feedback (MiT-B0)"),
    "oracle": Method("servo", "oracle", "Oracle-mask feedback"),
    "true_distance": Method("servo", "true_distance", "True-distance feedback (no perception)"),
}
# the table's rows (the honest-benchmark issue's): the paper's baselines, the shipped PourIt!, the two-stage CAM,
# flow, the supervised bound and the references; the MiT-B0 one-stage rows (pourit_paper, cam_mit,
# supervised_mit) on request, --methods
DEFAULT_METHODS = ("pose_only", "afa", "pourit", "cam", "flow", "supervised", "oracle", "true_distance")


def run_table(
    methods: list[str],
    scenes: list[str],
    episodes: int,
    seed: int = 0,
    workers: int = 2,
    env_kwargs: dict | None = None,
    progress: Callable[[int], None] | None = None,
    threads: int | None = None,
    backend: str = "process",
    address: str | None = None,
) -> tuple[dict, list[dict]]:
    """Summaries ``{method: {scene: summary}}`` and every episode's record (with method and scene).

    ``backend``/``address``: as :func:`policies.evaluate.evaluate`'s; on Ray, every cell runs in one session.
    """
    for m in methods:
        if m not in METHODS:
            raise ValueError(f"unknown method {m!r}; expected one of {sorted(METHODS)}")
    for s in scenes:
        if s not in SCENES:
            raise ValueError(f"unknown scene {s!r}; expected one of {sorted(SCENES)}")
    table: dict[str, dict] = {}
    records: list[dict] = []
    with contextlib.ExitStack() as session:
        if backend == "ray":
            from policies.ray_backend import ray_session

            session.enter_context(ray_session(workers, address))
        for m in methods:
            spec = METHODS[m]
            table[m] = {}
            for s in scenes:
                res = evaluate(SCENES[s], spec.policy, episodes, seed=seed, perception=spec.perception,
                               workers=workers, env_kwargs=env_kwargs, progress=progress, threads=threads,
                               backend=backend, address=address)
                table[m][s] = summarise(res)
                records += [{"method": m, "scene": s, **r} for r in to_records(res)]
    return table, records


def _rate(s: dict) -> str:
    return f"{100 * s['success_rate']:.1f} [{100 * s['ci_low']:.0f}–{100 * s['ci_high']:.0f}]"


def markdown(table: dict, scenes: list[str], episodes: int, seed: int, paper: bool = True) -> str:
    head = [MOTION_LABELS[s] for s in scenes]
    lines = [
        f"Pouring success rate, % [95 % Wilson interval], {episodes} episodes per cell (seeds {seed}–"
        f"{seed + episodes - 1})",
        "",
        "| method | " + " | ".join(head) + " | mean spill % | mean in target % |",
        "|---|" + "---:|" * len(scenes) + "---:|---:|",
    ]
    for m, row in table.items():
        spill = 100 * np.mean([row[s]["mean_spilled"] for s in scenes])
        poured = 100 * np.mean([row[s]["mean_in_target"] for s in scenes])
        lines.append(f"| {METHODS[m].label} | " + " | ".join(_rate(row[s]) for s in scenes)
                     + f" | {spill:.1f} | {poured:.1f} |")
    lines += ["", "Failures by cause (episodes, all scenes; policies/failure.py):", "",
              "| method | " + " | ".join(CAUSES) + " |", "|---|" + "---:|" * len(CAUSES)]
    for m, row in table.items():
        counts = {c: sum(row[s].get("failures", {}).get(c, 0) for s in scenes) for c in CAUSES}
        lines.append(f"| {METHODS[m].label} | " + " | ".join(str(counts[c]) for c in CAUSES) + " |")
    with_paper = [m for m in table if METHODS[m].paper]
    if paper and with_paper and set(scenes) == set(SCENES):
        lines += ["", "Paper (real robot, 15 attempts per cell): "
                  + "; ".join(f"{METHODS[m].label} " + " / ".join(f"{v:.1f}" for v in METHODS[m].paper)
                              for m in with_paper)]
    return "\n".join(lines)


def merge(paths: list[Path], out: Path | None = None) -> dict:
    """One table from several runs' JSON (e.g. one method per run); they must share episodes and seed."""
    runs = [json.loads(Path(p).read_text()) for p in paths]
    keys = {(r["episodes"], r["seed"]) for r in runs}
    if len(keys) != 1:
        raise ValueError(f"runs differ in (episodes, seed): {sorted(keys)}; only like runs can be merged")
    table: dict = {}
    for r in runs:
        table.update(r["table"])
    episodes, seed = keys.pop()
    scenes = [s for s in SCENES if all(s in row for row in table.values())]
    elapsed = sum(r.get("elapsed_s", 0.0) for r in runs)
    md = markdown(table, scenes, episodes, seed)
    md += f"\n\n{elapsed / 60:.1f} min in all ({len(runs)} runs) on {platform.machine()}"
    print(md)
    merged = {"episodes": episodes, "seed": seed, "elapsed_s": elapsed, "machine": runs[0].get("machine"),
              "workers": runs[0].get("workers"), "table": table}
    if out:
        write_text_atomic(out, json.dumps(merged, indent=2))
        write_text_atomic(out.with_suffix(".md"), md + "\n")
    return merged


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=30, help="episodes per cell")
    parser.add_argument("--seed", type=int, default=0, help="first episode seed")
    parser.add_argument("--methods", nargs="+", default=list(DEFAULT_METHODS), help=f"rows ({sorted(METHODS)})")
    parser.add_argument("--scenes", nargs="+", default=list(SCENES), help="columns (static, linear, random)")
    parser.add_argument("--scene-file", default="seen", metavar="FILE_OR_NAME",
                        help="what episodes are drawn from: a JSON scene file, or a shipped scene's name "
                             "(seen, unseen, validation — tune on validation with seeds of its own, e.g. --seed 1000)")
    parser.add_argument("--workers", type=int, default=2, help="worker processes (one simulator each)")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch threads per worker for learned perception (default: cores / workers)")
    parser.add_argument("--json", type=Path, default=None, help="write the table as JSON (and .md beside it)")
    parser.add_argument("--episodes-out", type=Path, default=None, help="every episode as JSON lines")
    parser.add_argument("--merge", type=Path, nargs="+", default=None, metavar="JSON",
                        help="combine tables written by earlier runs (same episodes and seed) instead of running")
    args = parser.parse_args(argv)
    if args.merge:
        return merge(args.merge, args.json)
    from pourit_gym.scene_config import resolve_scene

    try:
        resolve_scene(args.scene_file)  # a bad file fails now, not in every worker
    except ValueError as exc:
        parser.error(f"--scene-file: {exc}")
    env_kwargs = {"scene": args.scene_file} if args.scene_file != "seen" else None
    try:  # an unwritable output fails now, not after the table has run
        for flag, path in (("--json", args.json), ("--episodes-out", args.episodes_out)):
            if path is not None:
                check_writable(path, flag)
    except ValueError as exc:
        parser.error(str(exc))
    from tqdm import tqdm

    t0 = time.perf_counter()
    total = len(args.methods) * len(args.scenes) * args.episodes
    with tqdm(total=total, desc="pouring", unit="ep", dynamic_ncols=True) as bar:
        table, records = run_table(args.methods, args.scenes, args.episodes, args.seed, args.workers,
                                   env_kwargs=env_kwargs, progress=bar.update, threads=args.threads)
    elapsed = time.perf_counter() - t0
    md = markdown(table, args.scenes, args.episodes, args.seed)
    md += f"\n\nscene: {args.scene_file}"
    md += f"\n\n{elapsed / 60:.1f} min on {platform.machine()} ({platform.processor() or platform.platform()}), " \
          f"{args.workers} worker(s)"
    print(md)
    out = {"episodes": args.episodes, "seed": args.seed, "scene": args.scene_file, "elapsed_s": elapsed,
           "workers": args.workers, "machine": platform.platform(), "table": table}
    if args.json:
        write_text_atomic(args.json, json.dumps(out, indent=2))
        write_text_atomic(args.json.with_suffix(".md"), md + "\n")
    if args.episodes_out:
        write_text_atomic(args.episodes_out, "".join(json.dumps(r) + "\n" for r in records))
    return out


if __name__ == "__main__":
    main()
