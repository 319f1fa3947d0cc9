"""Perception scored on the frames a controller sees: every step of pose-only pours, against the simulator's truth.

    python -m benchmarks.loop_frames --pours 8 --seed 600 --json results/loop_frames.json
    python -m benchmarks.loop_frames --scenes validation --models oracle pourit --pours 4

The segmentation splits hold mid-pour positives and their empty twins; a controller spends most of its time
elsewhere — a full source before the onset, the dribble after the pour, glass edges with nothing flowing — where
a mask firing on the wrong thing is a false stream that mIoU cannot see. So this records every control step of
``--pours`` pours per scene, driven by the pose-only pourer (so the frames do not depend on the perception under
test), and runs each model's perception on them exactly as the env does (the same adapter, the same estimated
poses, its stream lifted and read the same way). Per model and scene:

* **false-stream rate**: confident readings (``distance_confidence`` ≥ ``--confident``, 0.5) on frames with no
  liquid in flight;
* **far readings**: of the confident readings on frames with a true crossing, the share more than 2 cm from it
  (both offsets from the *estimated* mouth, so the pose stub's error is not counted against the perception);
* **coverage**: confident readings on frames with liquid in flight;
* **mIoU** of the stream mask on these frames (the segmentation benchmark's definition);
* the same split by the source's material (glass / opaque) and by liquid, and a **reliability table**: the
  confident readings by confidence bin, with their median error and their share beyond 2 cm.

The oracle row (the simulator's ground-truth mask, through the same lifting) is the reference: what is left there
is the pose stub's and the lifting's share. Frames are recorded once per scene and shared by every model.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.machine import command_line, machine_description
from perception.geometry.lifting import liquid_to_target_distance
from perception.io.output_files import check_writable, write_text_atomic
from perception.metrics import ConfusionMeter
from perception.registry import check_key, is_shipped
from policies import PoseOnlyPourer, PourerConfig
from pourit_gym.camera import Camera
from pourit_gym.env import PourEnv
from pourit_gym.liquid_distance import estimated_mouth_center
from pourit_gym.perception_adapter import PERCEPTION_NAMES, PerceptionContext, make_perception_adapter
from pourit_gym.pose_stub import PoseEstimate
from pourit_gym.scene_config import resolve_scene
from pourit_gym.target_motion import MOTION_MODES

SCENES = ("validation", "seen", "unseen", "novel_probe")
MODELS = ("oracle", "pourit", "cam", "supervised")  # the default rows: the reference and the shipped CNN models
BINS = (0.5, 0.6, 0.7, 0.8, 0.9, 1.0001)  # confidence bins of the reliability table
FAR_M = 0.02  # a reading this far from the true crossing would steer the servo wrong


@dataclass(frozen=True)
class FrameView:
    """What the perception adapters read of a rendered frame (the image and, for the oracle, the true mask), kept
    instead of the whole :class:`~pourit_gym.renderer.Frame` so that a scene's frames fit in memory."""

    rgb: np.ndarray
    liquid_mask: np.ndarray


@dataclass(frozen=True)
class LoopFrame:
    """One control step of a recorded pour: what perception is given, and the truth it is scored against."""

    pour: int  # index of the pour in its scene (a model's state is reset between pours)
    frame: FrameView
    camera: Camera
    source: PoseEstimate
    target: PoseEstimate
    flying: np.ndarray  # (N, 3) liquid in flight
    true_offset: np.ndarray  # (2,) the true particles' crossing from the estimated mouth; NaN without one
    glass_source: bool
    liquid: str


def record(scene: str, pours: int, seed: int) -> list[LoopFrame]:
    """Every step of ``pours`` pose-only pours of ``scene`` (seeds ``seed``.., the motions in turn)."""
    resolved = resolve_scene(scene)
    envs = {m: PourEnv(motion=m, scene=resolved, perception="none") for m in MOTION_MODES}
    frames: list[LoopFrame] = []
    try:
        for i in range(pours):
            env = envs[MOTION_MODES[i % len(MOTION_MODES)]]
            policy = PoseOnlyPourer(PourerConfig(control_hz=env.control_hz))
            obs, _ = env.reset(seed=seed + i)
            policy.reset()
            while True:
                est = env.pose_estimates()
                flying = env.liquid.flying_positions().copy()
                offset, valid = liquid_to_target_distance(flying, estimated_mouth_center(est["target"]),
                                                          min_points=2)
                rendered = env.render_frame()
                true_offset = np.asarray(offset, float) if valid else np.full(2, np.nan)
                frames.append(LoopFrame(i, FrameView(rendered.rgb, rendered.liquid_mask), env.camera, est["source"],
                                        est["target"], flying, true_offset, env.episode.source.is_glass,
                                        env.episode.liquid.name))
                obs, _, terminated, truncated, _ = env.step(policy.act(obs))
                if terminated or truncated:
                    break
    finally:
        for env in envs.values():
            env.close()
    return frames


@dataclass
class Reading:
    valid: bool
    confidence: float
    offset: np.ndarray
    score: np.ndarray  # the map scored for mIoU


def perceive_all(model: Any, frames: list[LoopFrame]) -> list[Reading]:
    """The reading of every frame by ``model`` (a perception key, or a segmenter object as ``gym.make`` takes),
    through the env's own perception adapter."""
    adapter = make_perception_adapter(model)
    readings, pour = [], None
    for f in frames:
        if f.pour != pour:
            adapter.reset()
            pour = f.pour
        context = PerceptionContext(lambda f=f: f.frame, f.camera, f.source, f.target, lambda f=f: f.flying,
                                    lambda: np.full(3, np.nan))
        seen = adapter.perceive(context)
        cam = getattr(seen.prediction, "cam", None)
        score = np.asarray(cam, np.float32) if cam is not None else seen.mask.astype(np.float32)
        readings.append(Reading(bool(seen.valid), float(seen.confidence), np.asarray(seen.offset, float), score))
    return readings


def score(frames: list[LoopFrame], readings: list[Reading], confident: float) -> dict:
    """The loop-frame metrics of one model on ``frames`` (see the module docstring)."""
    meter = ConfusionMeter()
    dry = wet = false = covered = 0
    dry_in = {"before_onset": 0, "after_pour": 0}  # dry frames before a pour's first / after its last wet frame
    false_in = dict.fromkeys(dry_in, 0)
    wet_steps: dict[int, list[int]] = {}
    for k, f in enumerate(frames):
        if len(f.flying):
            wet_steps.setdefault(f.pour, []).append(k)
    errors: list[tuple[float, float]] = []  # (confidence, error m) of confident readings with a true crossing
    for k, (f, r) in enumerate(zip(frames, readings)):
        meter.update(r.score, f.frame.liquid_mask)
        sure = r.valid and r.confidence >= confident
        if len(f.flying) == 0:
            dry += 1
            false += sure
            steps = wet_steps.get(f.pour, [])
            when = "before_onset" if not steps or k < steps[0] else "after_pour" if k > steps[-1] else None
            if when is not None:
                dry_in[when] += 1
                false_in[when] += sure
        else:
            wet += 1
            covered += sure
        if sure and np.all(np.isfinite(f.true_offset)):
            errors.append((r.confidence, float(np.linalg.norm(r.offset - f.true_offset))))
    err = np.array([e for _, e in errors])
    return {
        "frames": len(frames), "dry_frames": dry, "wet_frames": wet,
        "false_stream_rate": false / dry if dry else None,
        **{f"false_stream_rate_{w}": false_in[w] / dry_in[w] if dry_in[w] else None for w in dry_in},
        "coverage": covered / wet if wet else None,
        "confident_readings": len(errors),
        "far_rate": float(np.mean(err > FAR_M)) if len(err) else None,
        "median_error_m": float(np.median(err)) if len(err) else None,
        "mIoU": meter.miou(),
        "reliability": _reliability(errors),
    }


def _reliability(errors: list[tuple[float, float]]) -> list[dict]:
    rows = []
    for lo, hi in zip(BINS[:-1], BINS[1:]):
        err = np.array([e for c, e in errors if lo <= c < hi])
        rows.append({"bin": [lo, min(hi, 1.0)], "readings": len(err),
                     "median_error_m": float(np.median(err)) if len(err) else None,
                     "far_rate": float(np.mean(err > FAR_M)) if len(err) else None})
    return rows


def _subset(frames: list[LoopFrame], readings: list[Reading], keep: Callable[[LoopFrame], bool]):
    pairs = [(f, r) for f, r in zip(frames, readings) if keep(f)]
    return [f for f, _ in pairs], [r for _, r in pairs]


def evaluate_scene(frames: list[LoopFrame], models: list[Any], confident: float) -> dict:
    """``{model: {"all": metrics, "glass": ..., "opaque": ..., "by_liquid": {liquid: metrics}}}``; a model is a
    perception key or a segmenter object (listed under its class name)."""
    out = {}
    liquids = sorted({f.liquid for f in frames})
    for model in models:
        readings = perceive_all(model, frames)
        row = {"all": score(frames, readings, confident)}
        for name, keep in (("glass", lambda f: f.glass_source), ("opaque", lambda f: not f.glass_source)):
            sub = _subset(frames, readings, keep)
            row[name] = score(*sub, confident) if sub[0] else None
        row["by_liquid"] = {liq: score(*_subset(frames, readings, lambda f, liq=liq: f.liquid == liq), confident)
                            for liq in liquids}
        out[model if isinstance(model, str) else type(model).__name__] = row
    return out


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", nargs="+", default=list(SCENES), metavar="SCENE",
                        help=f"asset sets: shipped names or JSON scene files (default: {' '.join(SCENES)})")
    parser.add_argument("--models", nargs="+", default=list(MODELS), metavar="KEY",
                        help=f"perception keys (default: {' '.join(MODELS)})")
    parser.add_argument("--pours", type=int, default=8, help="pose-only pours recorded per scene (default: 8)")
    parser.add_argument("--seed", type=int, default=500, help="first pour's seed (default: 500)")
    parser.add_argument("--confident", type=float, default=0.5, help="confidence a reading must reach (default 0.5)")
    parser.add_argument("--json", type=Path, default=None, help="write the results as JSON here")
    args = parser.parse_args(argv)
    try:
        for m in args.models:
            check_key(m, PERCEPTION_NAMES, "model")
            if not is_shipped(m):
                raise ValueError(f"model {m!r} has no shipped checkpoint in this checkout")
        for s in args.scenes:
            resolve_scene(s)
        if args.pours < 1:
            raise ValueError(f"--pours must be >= 1, got {args.pours}")
        if not 0.0 <= args.confident <= 1.0:
            raise ValueError(f"--confident must be in [0, 1], got {args.confident}")
        if args.json:
            check_writable(args.json, "--json")
    except ValueError as exc:
        parser.error(str(exc))
    results: dict = {"pours": args.pours, "seed": args.seed, "confident": args.confident,
                     "machine": machine_description(),
                     "command": command_line("benchmarks.loop_frames", argv),
                     "scenes": {}}
    for scene in args.scenes:
        frames = record(scene, args.pours, args.seed)
        results["scenes"][str(scene)] = evaluate_scene(frames, args.models, args.confident)
    from benchmarks.report import loop_frames_table

    print(loop_frames_table(results))
    if args.json:
        write_text_atomic(args.json, json.dumps(results, indent=2))
    return results


if __name__ == "__main__":
    main()
