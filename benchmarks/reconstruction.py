"""3D stream reconstruction and liquid-to-target distance against the simulator's truth.

    python -m benchmarks.reconstruction --episodes 6 --json results/reconstruction.json

Over recorded pours (the pose-only pourer, all three motion modes), every frame
with liquid in view is lifted to 3D (skeleton → ray–plane intersection on the
source's stream plane, paper Sec. 3.5) and compared with the true particles:

* **point error**: distance from each lifted point to the true stream (the
  polyline through the flying particles in emission order), in mm;
* **distance error**: |perceived − true| liquid-to-target offset, in mm, on frames
  where both exist (:func:`perception.geometry.lifting.liquid_to_target_distance`).

Rows: (a) ground-truth mask + true poses, (b) ground-truth mask + pose-stub
poses (what the env's ``perception="oracle"`` sees), (c) the shipped PourIt! model's
mask + pose-stub poses (``perception="pourit"``, the shipped PourIt!), when its checkpoint is there.
Target for (a): median point error ≤ 5 mm and median distance error ≤ 5 mm.
"""

from __future__ import annotations

import argparse
import json
import platform
from pathlib import Path

import numpy as np

from benchmarks.machine import command_line, machine_description
from perception.factory import make_perception
from perception.geometry.lifting import liquid_to_target_distance
from perception.io.output_files import write_text_atomic
from perception.registry import POURIT, is_shipped
from policies import PoseOnlyPourer
from pourit_gym.env import PourEnv
from pourit_gym.liquid_distance import estimated_mouth_center, lift_stream
from pourit_gym.liquid_render import MAX_GAP
from pourit_gym.pose_stub import PoseEstimate
from pourit_gym.registration import MAX_EPISODE_STEPS
from pourit_gym.target_motion import MOTION_MODES

TARGET_MM = 5.0


def distance_to_polyline(points: np.ndarray, chain: np.ndarray) -> np.ndarray:
    """Distance of each point to the polyline through ``chain`` (segments longer than MAX_GAP are gaps)."""
    if len(chain) == 1:
        return np.linalg.norm(points - chain[0], axis=1)
    a, b = chain[:-1], chain[1:]
    keep = np.linalg.norm(b - a, axis=1) < MAX_GAP
    a, b = a[keep], b[keep]
    if len(a) == 0:
        return np.min(np.linalg.norm(points[:, None] - chain[None], axis=2), axis=1)
    ab = b - a
    t = np.einsum("pkd,kd->pk", points[:, None] - a[None], ab) / np.maximum(np.einsum("kd,kd->k", ab, ab), 1e-12)
    closest = a[None] + np.clip(t, 0, 1)[..., None] * ab[None]
    return np.min(np.linalg.norm(points[:, None] - closest, axis=2), axis=1)


def _truth_as_estimate(position: np.ndarray, rotation: np.ndarray, size: np.ndarray) -> PoseEstimate:
    return PoseEstimate(position, rotation, size, np.zeros(3), 0.0)


def collect(episodes: int, seed: int, segmenter=None) -> dict[str, dict[str, list[float]]]:
    rows = ["gt_mask_true_pose", "gt_mask_stub_pose"] + (["pourit_mask_stub_pose"] if segmenter is not None else [])
    errors = {row: {"points": [], "distance": []} for row in rows}
    envs = {m: PourEnv(motion=m, perception="none") for m in MOTION_MODES}
    policy = PoseOnlyPourer()
    for ep in range(episodes):
        env = envs[MOTION_MODES[ep % len(MOTION_MODES)]]
        obs, _ = env.reset(seed=seed + ep)
        policy.reset()
        for _ in range(MAX_EPISODE_STEPS):
            obs, _, term, trunc, info = env.step(policy.act(obs))
            frame = env.render_frame()
            particles = env.liquid.flying_positions()
            if frame.liquid_mask.sum() >= 15 and len(particles) >= 2:
                true_offset = np.asarray(info["true_distance"])
                ep_scene = env.episode
                (src_c, src_R), (tgt_c, tgt_R) = env.true_poses()["source"], env.true_poses()["target"]
                src, tgt = ep_scene.source, ep_scene.target
                truth = {  # true sizes too: the lifting drops mask pixels inside the source's body
                    "source": _truth_as_estimate(src_c, src_R, np.array([src.height, 2 * src.max_radius])),
                    "target": _truth_as_estimate(tgt_c, tgt_R, np.array([tgt.height, 2 * tgt.max_radius])),
                }
                cases = [
                    ("gt_mask_true_pose", truth, frame.liquid_mask),
                    ("gt_mask_stub_pose", env.pose_estimates(), frame.liquid_mask),
                ]
                if segmenter is not None:
                    est = env.pose_estimates()
                    pred = segmenter.predict_with_poses(frame.rgb, env.camera.K, env.camera.T_world_cam,
                                                        est["source"], est["target"])
                    cases.append(("pourit_mask_stub_pose", est, pred.mask))
                for row, est, mask in cases:
                    stream = lift_stream(mask, env.camera, est["source"])
                    if len(stream) == 0:
                        continue
                    errors[row]["points"].extend((1000 * distance_to_polyline(stream, particles)).tolist())
                    offset, valid = liquid_to_target_distance(stream, estimated_mouth_center(est["target"]))
                    if valid and np.all(np.isfinite(true_offset)):
                        errors[row]["distance"].append(1000 * float(np.linalg.norm(offset - true_offset)))
            if term or trunc:
                break
    for env in envs.values():
        env.close()
    return errors


def summarise(errors: dict[str, dict[str, list[float]]]) -> list[dict]:
    rows = []
    for name, e in errors.items():
        pts, dist = np.asarray(e["points"]), np.asarray(e["distance"])
        rows.append(
            {
                "row": name,
                "points": int(pts.size),
                "point_median_mm": float(np.median(pts)) if pts.size else float("nan"),
                "point_p90_mm": float(np.percentile(pts, 90)) if pts.size else float("nan"),
                "distance_frames": int(dist.size),
                "distance_median_mm": float(np.median(dist)) if dist.size else float("nan"),
            }
        )
    if "pourit_mask_stub_pose" not in errors:
        rows.append({"row": "pourit_mask_stub_pose", "status": "needs the PourIt! checkpoint (issue 5)"})
    return rows


LABELS = {
    "gt_mask_true_pose": "(a) GT mask + true pose",
    "gt_mask_stub_pose": "(b) GT mask + pose-stub pose",
    "pourit_mask_stub_pose": "(c) PourIt! mask + pose-stub pose",
}


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=6, help="recorded pours (default: 6, cycling the motions)")
    parser.add_argument("--seed", type=int, default=100, help="first episode seed (default: 100)")
    parser.add_argument("--json", type=Path, default=None, help="write the results as JSON here")
    args = parser.parse_args(argv)
    segmenter = None
    if is_shipped(POURIT):
        segmenter = make_perception(POURIT)
    rows = summarise(collect(args.episodes, args.seed, segmenter))
    print(f"3D stream reconstruction, {args.episodes} pours (seeds {args.seed}..), {platform.machine()}")
    print("| row | stream point error median / p90 (mm) | distance error median (mm) | frames |")
    print("|---|---:|---:|---:|")
    for r in rows:
        if "status" in r:
            print(f"| {LABELS[r['row']]} | {r['status']} | | |")
            continue
        print(
            f"| {LABELS[r['row']]} | {r['point_median_mm']:.1f} / {r['point_p90_mm']:.1f} "
            f"| {r['distance_median_mm']:.1f} | {r['distance_frames']} |"
        )
    a = rows[0]
    ok = a["point_median_mm"] <= TARGET_MM and a["distance_median_mm"] <= TARGET_MM
    print(f"target (a) ≤ {TARGET_MM:.0f} mm both: {'met' if ok else 'NOT met'}")
    if args.json:
        command = command_line("benchmarks.reconstruction", argv)
        write_text_atomic(args.json, json.dumps({"episodes": args.episodes, "seed": args.seed,
                                                 "machine": machine_description(), "command": command,
                                                 "rows": rows}, indent=2))
    return rows


if __name__ == "__main__":
    main()
