"""Does a wrong perception do harm? The servo fed a phantom stream against the pose-only pourer, same seeds.

    python -m benchmarks.wrong_perception --episodes 10 --json results/wrong_perception.json

A learned mask that fires on a glass source's edge reports a stream before any liquid leaves, after the pour, and
at the wrong place during it — with high confidence, smooth, starting at the lip (the loop-frame benchmark counts
how often). :class:`PhantomStream` is that failure made systematic: every frame with the source tilted past
``from_tilt`` it draws a stream hanging straight down from the estimated lip to below the target mouth — a
confident reading of a stream that clung to the lip, a few centimetres short of where the model says liquid
lands (outside a mouth of ordinary size), whether anything flows or not. A servo that followed it would tilt
back at the onset, aim centimetres the wrong way and never pour; one that checks readings against the wrist
(``PourerConfig``'s guards: docs/controller.md) pours as the pose-only pourer does. The table is the success
of both on the validation scene (the scene the guards were chosen on) and their paired difference.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np

from benchmarks.machine import command_line, machine_description
from perception.geometry.lifting import mouth_center
from perception.io.output_files import check_writable, write_text_atomic
from policies.observation import estimated_lip
from policies.statistics import paired_comparison
from pourit_gym.pose_stub import PoseEstimate
from pourit_gym.registration import ENV_ID_BY_MOTION

MOTIONS = ENV_ID_BY_MOTION  # target motion -> env id, as the pouring table's columns
UNGUARDED = "benchmarks.wrong_perception:unguarded_servo"
LABELS = {UNGUARDED: "servo without its guards"}


def unguarded_servo(control_hz: float = 10.0):
    """The visual servo with every guard against a wrong perception off (what it was before them), for contrast."""
    from policies import PourerConfig, VisualServoPourer

    return VisualServoPourer(PourerConfig(control_hz=control_hz, onset_readings=1, consistency_gate=float("inf"),
                                          hold_unconfirmed=False, wrist_recent=0.0, refute_visual_start=False,
                                          dry_reading_limit=float("inf")))


class PhantomStream:
    """A segmenter that sees a stream hanging from the estimated source lip whenever the source is tilted (no image
    is read): confident, smooth, lip-connected, and unrelated to the liquid. Picklable, so it runs in workers."""

    def __init__(self, from_tilt_deg: float = 20.0, below_mouth: float = 0.015, width_px: int = 3) -> None:
        if not 0.0 <= from_tilt_deg < 90.0:
            raise ValueError(f"from_tilt_deg must be in [0, 90), got {from_tilt_deg!r}")
        self.from_tilt = np.radians(from_tilt_deg)
        self.below_mouth, self.width_px = below_mouth, width_px

    def predict(self, rgb: np.ndarray) -> np.ndarray:
        raise ValueError("PhantomStream draws from the estimated poses: the env calls predict_with_poses")

    def predict_with_poses(self, rgb: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray, source: PoseEstimate,
                           target: PoseEstimate) -> np.ndarray:
        mask = np.zeros(rgb.shape[:2], np.uint8)
        axes = np.asarray(source.rotation, float)
        if np.arccos(np.clip(axes[2, 1], -1.0, 1.0)) < self.from_tilt:  # upright enough: nothing drawn
            return mask.astype(bool)
        lip = estimated_lip(source.position, axes, source.size, 1.0)  # the mouth's lowest point, at the spout
        bottom = mouth_center(target.position, target.rotation, target.size[0])[2] - self.below_mouth
        if lip[2] <= bottom:
            return mask.astype(bool)
        points = np.stack([np.full(24, lip[0]), np.full(24, lip[1]), np.linspace(lip[2], bottom, 24)], axis=1)
        cam = (points - T_world_cam[:3, 3]) @ T_world_cam[:3, :3]  # world -> camera frame
        if np.any(cam[:, 2] <= 1e-6):
            return mask.astype(bool)
        uv = np.stack([K[0, 0] * cam[:, 0] / cam[:, 2] + K[0, 2], K[1, 1] * cam[:, 1] / cam[:, 2] + K[1, 2]], 1)
        cv2.polylines(mask, [np.round(uv).astype(np.int32)], False, 1, self.width_px)
        return mask.astype(bool)


def run(episodes: int, seed: int, scene: str, workers: int, policies: tuple[str, ...]) -> dict:
    from policies.evaluate import Cell, evaluate_cells, summarise, to_records

    cells, keys = [], []
    for motion, env_id in MOTIONS.items():
        cells.append(Cell(env_id, "pose-only", episodes, seed, "none", {"scene": scene}))
        keys.append(("pose-only", motion))
        for policy in policies:
            cells.append(Cell(env_id, policy, episodes, seed, PhantomStream(), {"scene": scene}))
            keys.append((f"{LABELS.get(policy, policy)} + phantom", motion))
    results = evaluate_cells(cells, workers=workers)
    table: dict = {}
    outcomes: dict = {}
    for (row, motion), res in zip(keys, results):
        table.setdefault(row, {})[motion] = summarise(res)
        outcomes.setdefault(row, []).extend(r["success"] for r in to_records(res))
    paired = {row: paired_comparison(outcomes[row], outcomes["pose-only"]).to_dict()
              for row in outcomes if row != "pose-only"}
    return {"table": table, "paired": paired}


def markdown(out: dict) -> str:
    lines = ["| pourer | " + " | ".join(MOTIONS) + " | vs pose-only (points, paired 95 %, McNemar p) |",
             "|---|" + "---:|" * len(MOTIONS) + "---:|"]
    for row, cells in out["table"].items():
        rates = " | ".join(f"{100 * cells[m]['success_rate']:.1f}" for m in MOTIONS)
        c = out["paired"].get(row)
        diff = "—" if c is None else (f"{100 * c['difference']:+.1f} [{100 * c['ci_low']:+.0f}, "
                                      f"{100 * c['ci_high']:+.0f}], p = {c['p_value']:.2g}")
        lines.append(f"| `{row}` | {rates} | {diff} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=10, help="episodes per motion (default: 10)")
    parser.add_argument("--seed", type=int, default=1000, help="first seed (default: 1000, the validation seeds)")
    parser.add_argument("--scene", default="validation", help="asset set (default: validation)")
    parser.add_argument("--policies", nargs="+", default=["servo", UNGUARDED],
                        help=f"pourers fed the phantom: names or module:factory entry points (default: servo "
                             f"{UNGUARDED})")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--json", type=Path, default=None, help="write the results as JSON here")
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.workers < 1:
        parser.error(f"--episodes and --workers must be >= 1, got {args.episodes} and {args.workers}")
    if args.json:
        try:
            check_writable(args.json, "--json")
        except ValueError as exc:
            parser.error(str(exc))
    out = run(args.episodes, args.seed, args.scene, args.workers, tuple(args.policies))
    out.update({"episodes": args.episodes, "seed": args.seed, "scene": args.scene, "machine": machine_description(),
                "command": command_line("benchmarks.wrong_perception", argv)})
    print(markdown(out))
    if args.json:
        write_text_atomic(args.json, json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
