"""Simulator speed: simulated seconds per wall-clock second over full pouring episodes.

    python -m benchmarks.sim_speed --episodes 6 --json results/sim_speed.json

Four loops, each running the pose-only pourer over the same seeded episodes (it ignores what perception says,
so every loop steps the same episode):

(a) physics only — ``env.step`` with ``perception="none"`` and no rendering
    (robot dynamics, IK, liquid particles);
(b) physics + rendering — (a) plus one 256² camera frame per 10 Hz control step
    (TinyRenderer, textured backdrop, liquid compositing, ground-truth mask);
(c) full loop — ``env.step`` with ``perception="oracle"`` (render, mask,
    skeleton, ray–plane lifting, distance) every step;
(d) full loop with the shipped PourIt! — ``perception="pourit"``: the learned model
    predicts the mask of every frame (the closed loop a user runs).

Targets on the 2-core reference machine: (a) ≥ 10×, (b) ≥ 3×, (c) and (d) ≥ 2× real time.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import gymnasium as gym

import pourit_gym  # noqa: F401
from benchmarks.machine import command_line, machine_description
from perception.io.output_files import write_text_atomic
from perception.registry import POURIT
from policies import PoseOnlyPourer, PourerConfig
from pourit_gym.registration import ENV_ID_BY_MOTION
from pourit_gym.scene_config import resolve_scene

TARGETS = {"physics": 10.0, "physics+render": 3.0, "full_oracle": 2.0, "full_pourit": 2.0}
PERCEPTION = {"full_oracle": "oracle", "full_pourit": POURIT}  # the others perceive nothing


def measure(mode: str, env_id: str, episodes: int, seed: int, scene: str = "seen") -> dict:
    perception = PERCEPTION.get(mode, "none")
    env = gym.make(env_id, perception=perception, scene=scene)
    sim = env.unwrapped
    policy = PoseOnlyPourer(PourerConfig(control_hz=sim.control_hz))
    sim_time = wall = 0.0
    steps = 0
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        policy.reset()
        t0 = time.perf_counter()
        while True:
            obs, _, term, trunc, info = env.step(policy.act(obs))
            if mode == "physics+render":
                sim.render_frame()
            steps += 1
            if term or trunc:
                break
        wall += time.perf_counter() - t0
        sim_time += info["time"]
    env.close()
    return {
        "mode": mode,
        "episodes": episodes,
        "steps": steps,
        "sim_seconds": sim_time,
        "wall_seconds": wall,
        "realtime_factor": sim_time / wall,
        "target": TARGETS[mode],
        "meets_target": sim_time / wall >= TARGETS[mode],
    }


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=6, help="episodes per loop (default: 6)")
    parser.add_argument("--motion", default="static", choices=list(ENV_ID_BY_MOTION), help="target motion")
    parser.add_argument("--scene", default="seen", metavar="NAME_OR_FILE",
                        help="the asset set: a shipped scene's name or a JSON scene file (default: seen)")
    parser.add_argument("--seed", type=int, default=0, help="first episode seed (default: 0)")
    parser.add_argument("--json", type=Path, default=None, help="write the results as JSON here")
    args = parser.parse_args(argv)
    try:
        resolve_scene(args.scene)
    except ValueError as exc:
        parser.error(str(exc))
    env_id = ENV_ID_BY_MOTION[args.motion]
    rows = [measure(mode, env_id, args.episodes, args.seed, args.scene) for mode in TARGETS]
    print(f"Simulator speed on {machine_description()} ({args.motion}, {args.scene}, {args.episodes} episodes)")
    print("| loop | sim s | wall s | × real time | target | met |")
    print("|---|---:|---:|---:|---:|:---:|")
    for r in rows:
        print(
            f"| {r['mode']} | {r['sim_seconds']:.1f} | {r['wall_seconds']:.1f} | {r['realtime_factor']:.1f} "
            f"| ≥ {r['target']:.0f} | {'yes' if r['meets_target'] else 'NO'} |"
        )
    if args.json:
        command = command_line("benchmarks.sim_speed", argv)
        write_text_atomic(args.json, json.dumps({"motion": args.motion, "scene": args.scene, "episodes": args.episodes,
                                                 "seed": args.seed, "machine": machine_description(),
                                                 "command": command, "rows": rows}, indent=2))
    return rows


if __name__ == "__main__":
    main()
