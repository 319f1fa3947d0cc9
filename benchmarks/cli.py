"""``pourit``: the command line.

    pourit bench                  # the main job: policies x scenes, a success table
    pourit evaluate --policy servo --perception pourit --motion linear --scene seen --episodes 20
    pourit demo --video pour.mp4  # one episode as a video with the liquid mask and lifted stream
    pourit speed                  # simulator speed (benchmarks/sim_speed.py)
    pourit collect --out data/pourit_sim   # the PourIt! sim dataset (train / test_seen / test_unseen / validation)
    pourit dataset check data/pourit_sim   # verify it; `pourit dataset sheet DIR` for contact sheets

User mistakes (unknown policy, bad scene file, bad value, an output path that
cannot be written) end with one line on stderr and exit status 2, not a
traceback; output paths are checked before the work starts, and a folder that a
refused or failed command made for its output is removed again if it stayed
empty. Ctrl-C ends any command with one line and exit status 130 (SIGTERM, as
``kill PID`` sends, the same with 143: the command's worker processes are
stopped, not left running), and every output is written whole or not at all (a
temporary file renamed when complete; a dataset stays marked as half-made until
``collect`` finishes).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform
import signal
import sys
import threading
import time
from pathlib import Path

from perception.io.output_files import atomic_output, check_writable, check_writable_dir, write_text_atomic
from pourit_gym.registration import ENV_ID_BY_MOTION, MAX_EPISODE_STEPS, MOTION_LABELS


class UserError(Exception):
    """A mistake in the command line or its inputs: reported in one line."""


class Terminated(KeyboardInterrupt):
    """SIGTERM (``kill PID``): raised in the main thread so that a command stops as on Ctrl-C, its workers with it."""


_TERMINATED = threading.Event()  # set by the SIGTERM handler: the signal may reach the code as another interrupt


def _on_sigterm(signum, frame) -> None:
    if not _TERMINATED.is_set():  # once: a second SIGTERM must not break off the first one's clean-up
        _TERMINATED.set()
        raise Terminated


class _Formatter(argparse.ArgumentDefaultsHelpFormatter):
    """Defaults in the help, except where the help already says what an unset (None) option means."""

    def _get_help_string(self, action):
        if action.default is None and "default" in (action.help or ""):
            return action.help
        return super()._get_help_string(action)


class _Parser(argparse.ArgumentParser):
    """argparse, with its errors in one line (it prints the usage first); ``--help`` still shows everything."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _progress(total: int, desc: str, unit: str = "ep"):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, dynamic_ncols=True, file=sys.stderr)


def _env_kwargs(args: argparse.Namespace) -> dict:
    """``--scene`` as the env's keyword (none for the default ``seen``), checked now: a bad file is one line."""
    if getattr(args, "scene", None) in (None, "seen"):
        return {}
    if args.scene in ENV_ID_BY_MOTION:
        raise UserError(f"--scene is the asset set (a shipped scene or a JSON file), not the target motion: "
                        f"use --motion {args.scene}")
    from pourit_gym.scene_config import resolve_scene

    return {"scene": resolve_scene(args.scene)}


def _format_rate(s: dict) -> str:
    return f"{100 * s['success_rate']:.1f} [{100 * s['ci_low']:.0f}–{100 * s['ci_high']:.0f}]"


def cmd_bench(args: argparse.Namespace) -> int:
    """The main job: a short run of ``benchmarks/pouring_success.py`` (the paper's Tab. 3)."""
    from benchmarks.pouring_success import DEFAULT_METHODS, METHODS, check_methods, markdown, run_table
    from perception.registry import is_shipped  # no torch in the parent before the workers fork

    # the default rows: the full table's, less any model whose checkpoint this checkout lacks
    methods = args.methods or [m for m in DEFAULT_METHODS if is_shipped(METHODS[m].perception)]
    check_methods(methods)
    env_kwargs = _env_kwargs(args)
    backend = _backend(args)  # every check before the progress bar: a refusal is one line, not a bar and a line
    if args.json:
        check_writable(args.json, "--json")
    scenes = list(ENV_ID_BY_MOTION)
    t0 = time.perf_counter()
    with _progress(len(methods) * len(scenes) * args.episodes, "bench") as bar:
        table, records = run_table(methods, scenes, args.episodes, args.seed, args.workers,
                                   env_kwargs=env_kwargs, progress=bar.update, **backend)
    elapsed = time.perf_counter() - t0
    print("\n" + markdown(table, scenes, args.episodes, args.seed))
    print(f"\n{elapsed:.0f} s on {platform.machine()} with {args.workers} worker(s); "
          "the full table: python -m benchmarks.pouring_success (50 episodes a cell)")
    if args.json:
        write_text_atomic(args.json, json.dumps({"episodes": args.episodes, "seed": args.seed, "elapsed_s": elapsed,
                                                 "table": table, "episodes_detail": records}, indent=2))
    return 0


def _backend(args: argparse.Namespace) -> dict:
    """``--backend``/``--address`` as evaluate's keywords, checked before any episode runs."""
    if args.address is not None and args.backend != "ray":
        raise UserError(f"--address {args.address!r} is for --backend ray, not --backend {args.backend}")
    if args.backend == "ray":
        from policies.ray_backend import check_address, import_ray

        try:
            import_ray()
        except RuntimeError as exc:
            raise UserError(str(exc)) from exc
        if args.address is not None:
            try:  # a cluster that is not there is one line within seconds, not Ray's endless retries
                check_address(args.address)
            except ConnectionError as exc:
                raise UserError(str(exc)) from None
    return {"backend": args.backend, "address": args.address}


def _check_choice(flag: str, value: str, allowed) -> None:
    """One line naming the flag and the value (and a renamed key's replacement)."""
    from perception.registry import check_key

    try:
        check_key(value, allowed, flag)
    except ValueError as exc:
        raise UserError(str(exc)) from None


def _check_policy(value: str) -> None:
    """A registered policy name, or a "module:factory" entry point that resolves to a policy (built once here)."""
    from policies.evaluate import POLICIES, make_policy

    if ":" not in value:
        _check_choice("--policy", value, POLICIES)
    else:
        make_policy(value)


def cmd_evaluate(args: argparse.Namespace) -> int:
    from benchmarks.pouring_success import parse_settings
    from policies.evaluate import evaluate, make_policy, summarise, to_records
    from pourit_gym.perception_adapter import PERCEPTION_NAMES

    _check_policy(args.policy)
    config = parse_settings(args.pourer_config or [], "--pourer-config") or None
    if config:
        make_policy(args.policy, config=config)  # an unknown or mistyped setting: one line, now
    _check_choice("--perception", args.perception, PERCEPTION_NAMES)
    kwargs = _env_kwargs(args)
    backend = _backend(args)  # every check before the progress bar: a refusal is one line, not a bar and a line
    if args.out:
        check_writable(args.out, "--out")
    with _progress(args.episodes, f"{args.policy}/{args.perception}/{args.motion}") as bar:
        res = evaluate(
            ENV_ID_BY_MOTION[args.motion], args.policy, args.episodes, seed=args.seed, perception=args.perception,
            workers=args.workers, env_kwargs=kwargs, progress=bar.update, policy_config=config, **backend,
        )
    s = summarise(res)
    print(
        f"{args.policy} ({args.perception}) on {MOTION_LABELS[args.motion]}, scene {args.scene}: "
        f"success {_format_rate(s)} %, "
        f"spilled {100 * s['mean_spilled']:.1f} %, |volume error| {100 * s['mean_abs_volume_error']:.1f} %"
    )
    if args.out:
        with atomic_output(args.out) as tmp, tmp.open("w") as f:
            for rec in to_records(res):
                f.write(json.dumps(rec) + "\n")
        print(f"per-episode results: {args.out}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from benchmarks.demo import record_demo
    from pourit_gym.perception_adapter import PERCEPTION_NAMES

    _check_policy(args.policy)
    _check_choice("--perception", args.perception, PERCEPTION_NAMES)
    check_writable(args.video, "--video")
    kwargs = _env_kwargs(args)
    with _progress(MAX_EPISODE_STEPS, "demo", unit="step") as bar:
        path = record_demo(ENV_ID_BY_MOTION[args.motion], args.video, seed=args.seed, policy=args.policy,
                           perception=args.perception, env_kwargs=kwargs, progress=bar.update)
    print(f"wrote {path}")
    return 0


def cmd_speed(args: argparse.Namespace) -> int:
    from benchmarks import sim_speed

    argv = ["--episodes", str(args.episodes), "--seed", str(args.seed), "--motion", args.motion, "--scene", args.scene]
    if args.json:
        argv += ["--json", str(check_writable(args.json, "--json"))]
    sim_speed.main(argv)
    return 0


def cmd_pick(args: argparse.Namespace) -> int:
    from perception.training.picking import pick_run

    best, scores = pick_run(args.runs)
    if args.seed_only:
        print(best.seed)
        return 0
    if not args.path_only:
        for s in scores:
            mark = "  <- picked" if s is best else ""
            print(f"{str(s.run):40s} seed {s.seed:3d}  validation mIoU {s.val_miou:5.1f} (iteration {s.step}){mark}")
    print(best.model)
    return 0


def _sizes(args: argparse.Namespace) -> dict:
    """The size flags of ``collect`` as given: None where the user did not pass one."""
    return {"train": args.train, "test_seen": args.test_seen, "test_unseen": args.test_unseen,
            "validation": args.validation}


def cmd_collect(args: argparse.Namespace) -> int:
    from policies import PoseOnlyPourer
    from pourit_gym.collect import PAPER_SIZES, CollectConfig, check_output, collect, planned_episodes

    kw = dict(
        seed=args.seed, tap_fraction=args.tap_fraction, frames_per_episode=args.frames_per_episode,
        min_liquid_pixels=args.min_liquid_pixels,
    )
    if args.hard_negatives is not None:  # else the preset's: 3 for the full dataset, none for --small
        kw["hard_negatives_per_episode"] = args.hard_negatives
    if args.onset_positives is not None:  # else none
        kw["onset_positives_per_episode"] = args.onset_positives
    if args.scene is not None:
        from pourit_gym.scene_config import resolve_scene

        kw["scene"] = resolve_scene(args.scene)
    kw["split_scenes"] = _split_scenes(args.scene_for)
    kw["splits"] = tuple(args.splits)
    given = {f"--{k.replace('_', '-')}": v for k, v in _sizes(args).items() if v is not None}
    if args.small:
        if given:  # the preset's sizes would silently win over the flags
            raise UserError(f"--small is a preset with its own split sizes: drop {', '.join(given)} "
                            "(or drop --small and give every size you want)")
        cfg = CollectConfig.small(**kw)
    else:
        sizes = {k: PAPER_SIZES[k] if v is None else v for k, v in _sizes(args).items()}
        cfg = CollectConfig(sizes=sizes, **kw)
    check_output(args.out, args.overwrite)  # before the progress bar: a refusal is one line
    check_writable_dir(args.out, "--out")
    with _progress(planned_episodes(cfg), "collect") as bar:
        summary = collect(args.out, cfg, driver=PoseOnlyPourer, workers=args.workers, progress=bar.update,
                          overwrite=args.overwrite)
    hard = {k: c["hard_negative"] for k, c in summary["counts"].items() if c["hard_negative"]}
    onset = {k: c.get("onset_positive", 0) for k, c in summary["counts"].items() if c.get("onset_positive")}
    sizes = ", ".join(f"{k} {v - hard.get(k, 0) - onset.get(k, 0)}" for k, v in summary["sizes"].items())
    extra = "".join(f"; {k} also {n} hard negatives" for k, n in hard.items())
    extra += "".join(f"; {k} also {n} onset positives" for k, n in onset.items())
    print(f"wrote {args.out}: {sizes} images{extra} ({summary['episodes']} episode pairs) "
          f"in {summary['generation_seconds']:.0f} s with {args.workers} worker(s)")
    return 0


def _split_scenes(items: list[str]) -> dict:
    """``--scene-for SPLIT=SCENE`` (repeatable) as {split: scene}."""
    from perception.data.format import SPLITS
    from pourit_gym.scene_config import resolve_scene

    out = {}
    for item in items:
        split, sep, path = item.partition("=")
        if not sep or not path:
            raise UserError(f"--scene-for wants SPLIT=SCENE (e.g. test_unseen=my.json), got {item!r}")
        _check_choice("--scene-for split", split, SPLITS)
        if split in out:
            raise UserError(f"--scene-for names {split!r} twice")
        out[split] = resolve_scene(path)
    return out


def cmd_dataset(args: argparse.Namespace) -> int:
    from perception.data import tools as dataset_tools

    if args.action == "check":
        report = dataset_tools.check_dataset(args.dir)
        print(report.format())
        return 0 if report.ok else 1
    if args.out:
        check_writable_dir(args.out, "--out")
    paths = dataset_tools.contact_sheets(args.dir, out=args.out, n=args.n, seed=args.seed)
    for p in paths:
        print(f"wrote {p}")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    """Train, or with ``--resume DIR`` continue an interrupted run: its saved config and settings, unless a flag
    says otherwise (and then the resume is refused, naming what differs)."""
    import dataclasses

    from perception.training.loop import TrainConfig, train
    from perception.training.state import TrainingInterrupted, resume_settings

    overrides = dict(
        method=args.method,
        seed=args.seed,
        iterations=args.iterations,
        use_pos=False if args.no_pos else None,
        use_neg=False if args.no_neg else None,
        threads=args.threads,
        device=args.device,
        contrast_weight=args.contrast_weight,
        teacher_checkpoint=str(args.teacher) if args.teacher is not None else None,
    )
    run: dict = {}
    out = args.out if args.out is not None else Path("runs/pourit")
    if args.resume is not None:
        if args.out is not None and args.out.resolve() != args.resume.resolve():
            raise UserError(f"--out {str(args.out)!r} and --resume {str(args.resume)!r} name different folders")
        if args.overwrite:
            raise UserError("--overwrite and --resume contradict each other: replace the run or continue it")
        out = args.resume
        saved_cfg, run = resume_settings(out)
        given = {k: v for k, v in overrides.items() if v is not None}
        cfg = (TrainConfig.from_file(args.config, **given) if args.config is not None
               else dataclasses.replace(saved_cfg, **given))
    else:
        if args.config is None:  # with --config, the config's method unless --method says otherwise
            overrides["method"] = args.method or "pourit"
        from perception.training.config import DEFAULT_CONFIG

        cfg = TrainConfig.from_file(args.config if args.config is not None else DEFAULT_CONFIG, **overrides)
    data = args.data if args.data is not None else run.get("data", Path("data/pourit_sim"))
    check_writable_dir(out, "--out" if args.resume is None else "--resume")  # /proc/x: the flag named, not errno
    try:
        path = train(cfg, data, out, stop_at=args.stop_at if args.stop_at is not None else run.get("stop_at"),
                     init=args.init if args.init is not None else run.get("init"),
                     save_every=args.save_every if args.save_every is not None else run.get("save_every"),
                     resume=args.resume is not None, overwrite=args.overwrite)
    except TrainingInterrupted as exc:  # one line: where the state is and the command that goes on
        return _interrupted_training("train", exc)
    print(f"wrote {path}")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    """Every stage of a shipped model's recipe, in order, resuming (perception/training/recipes.py)."""
    from perception.training.recipes import recipe_for, reproduce
    from perception.training.state import TrainingInterrupted

    recipe = recipe_for(args.model)
    try:
        reproduce(recipe, args.seed, args.data, args.runs, dry_run=args.dry_run, overwrite=args.overwrite)
    except TrainingInterrupted as exc:  # one line: where the state is and the command that goes on
        return _interrupted_training("reproduce", exc)
    return 0


def _interrupted_training(command: str, exc: BaseException) -> int:
    """The one line of a training stopped by Ctrl-C (130) or SIGTERM (143), saying how to go on."""
    chain = [exc, exc.__context__, exc.__cause__]  # a stage's TrainingInterrupted re-raised with the stage's name
    if any(getattr(e, "terminated", False) for e in chain) or _TERMINATED.is_set():
        print(f"pourit {command}: terminated; {exc}", file=sys.stderr)
        return 143
    print(f"pourit {command}: {exc}", file=sys.stderr)
    return 130


def build_parser() -> argparse.ArgumentParser:
    from perception.registry import LABELS, METHODS  # torch-free: the names, not the models
    from pourit_gym.scene_config import SCENE_NAMES

    perception_help = "; ".join(f"{k}: {v}" for k, v in LABELS.items())
    scene_help = f"the asset set: a shipped scene ({', '.join(SCENE_NAMES)}) or a JSON scene file"
    policy_help = "pose-only, servo, or a 'package.module:factory' entry point returning a policy"
    fmt = _Formatter
    parser = _Parser(prog="pourit", description="PourIt! gym: simulated vision-based robotic pouring.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def common(p: argparse.ArgumentParser, episodes: int) -> None:
        p.add_argument("--seed", type=int, default=0, help="first episode seed")
        p.add_argument("--episodes", type=int, default=episodes, help="episodes (per cell)")
        p.add_argument("--scene", default="seen", metavar="NAME_OR_FILE", help=scene_help)

    def backend_options(p: argparse.ArgumentParser) -> None:
        p.add_argument("--backend", default="process", choices=("process", "ray"),
                       help="where episodes run: worker processes here, or Ray tasks (pip install -e '.[cluster]')")
        p.add_argument("--address", default=None,
                       help="with --backend ray: HEAD:6379 of a running Ray cluster; None starts a local instance")

    p = sub.add_parser("bench", help="short benchmark: policies x scenes, success table", formatter_class=fmt)
    common(p, 5)
    p.add_argument("--workers", type=int, default=2, help="worker processes")
    p.add_argument("--methods", nargs="+", default=None,
                   help="rows (default: every row of Tab. 3 whose checkpoint ships)")
    p.add_argument("--json", type=Path, default=None, help="also write the table as JSON")
    backend_options(p)
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("evaluate", help="evaluate one policy in one scene", formatter_class=fmt)
    common(p, 10)
    p.add_argument("--policy", default="servo", help=policy_help)
    p.add_argument("--perception", default="pourit", help=perception_help)
    p.add_argument("--motion", default="static", choices=list(ENV_ID_BY_MOTION), help="target motion")
    p.add_argument("--workers", type=int, default=2, help="worker processes")
    p.add_argument("--out", type=Path, default=None, help="per-episode results as JSON lines")
    p.add_argument("--pourer-config", nargs="+", default=None, metavar="KEY=VALUE",
                   help="PourerConfig settings replacing the scripted pourer's defaults, VALUE as JSON "
                        "(e.g. bias_gain=0.5)")
    backend_options(p)
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("demo", help="record one episode as a video", formatter_class=fmt)
    p.add_argument("--video", type=Path, default=Path("pour.mp4"), help="output .mp4 (or .png for a contact strip)")
    p.add_argument("--motion", default="static", choices=list(ENV_ID_BY_MOTION), help="target motion")
    p.add_argument("--scene", default="seen", metavar="NAME_OR_FILE", help=scene_help)
    p.add_argument("--policy", default="servo", help=policy_help)
    p.add_argument("--perception", default="pourit", help=perception_help)
    p.add_argument("--seed", type=int, default=0, help="episode seed")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("speed", help="simulator speed benchmark", formatter_class=fmt)
    p.add_argument("--episodes", type=int, default=6, help="episodes per loop")
    p.add_argument("--seed", type=int, default=0, help="first episode seed")
    p.add_argument("--motion", default="static", choices=list(ENV_ID_BY_MOTION), help="target motion")
    p.add_argument("--scene", default="seen", metavar="NAME_OR_FILE", help=scene_help)
    p.add_argument("--json", type=Path, default=None, help="also write JSON")
    p.set_defaults(func=cmd_speed)

    from perception.data.format import SPLITS
    from perception.training.config import DEFAULT_CONFIG
    from pourit_gym.collect import PAPER_SIZES

    p = sub.add_parser("collect", help="make the PourIt! sim dataset (paired full/empty pours, tap scenes)",
                       formatter_class=fmt)
    p.add_argument("--out", type=Path, default=Path("data/pourit_sim"), help="output directory")
    p.add_argument("--seed", type=int, default=0, help="dataset seed (episode seeds derive from it)")
    p.add_argument("--workers", type=int, default=2, help="worker processes (the result does not depend on it)")
    p.add_argument("--small", action="store_true",
                   help="tiny preset (24/8/8/8 images) for tests, in seconds (not with the size flags below)")
    # default None: a size the user gave is told from the default (--small refuses it); the paper's filled in after
    p.add_argument("--train", type=int, default=None, help=f"train images (even) (default: {PAPER_SIZES['train']})")
    p.add_argument("--test-seen", type=int, default=None,
                   help=f"test_seen images (even) (default: {PAPER_SIZES['test_seen']})")
    p.add_argument("--test-unseen", type=int, default=None,
                   help=f"test_unseen images (even) (default: {PAPER_SIZES['test_unseen']})")
    p.add_argument("--validation", type=int, default=None,
                   help="validation images (even; the validation scene, for tuning and checkpoint selection) "
                        f"(default: {PAPER_SIZES['validation']})")
    p.add_argument("--tap-fraction", type=float, default=0.17, help="fraction of each split from tap scenes")
    p.add_argument("--frames-per-episode", type=int, default=6, help="pairs sampled per pouring episode")
    p.add_argument("--min-liquid-pixels", type=int, default=15, help="stream pixels for a frame to count as flowing")
    p.add_argument("--hard-negatives", type=int, default=None, metavar="N",
                   help="per train pour: N tilted frames of the full run with no stream, each with its empty twin "
                        "(label 0 both; what the shipped PourIt!'s fifth round reads); default 3, none with --small")
    p.add_argument("--onset-positives", type=int, default=None, metavar="N",
                   help="per train pour: N frames of the stream's first steps (a thin first stream), each with its "
                        "empty twin (marked onset_positive; read with the config key onset_positives); default 0")
    p.add_argument("--scene", default=None, metavar="NAME_OR_FILE",
                   help="the asset set for every split, in place of each split's own (train and test_seen: seen; "
                        "test_unseen: unseen; validation: validation): a shipped scene or a JSON scene file")
    p.add_argument("--scene-for", action="append", default=[], metavar="SPLIT=SCENE",
                   help="the asset set of one split (repeatable; wins over --scene for that split)")
    p.add_argument("--splits", nargs="+", choices=SPLITS, default=list(SPLITS),
                   help="make only these splits (each exactly as in the full dataset)")
    p.add_argument("--overwrite", action="store_true", help="replace a dataset already in --out")
    p.set_defaults(func=cmd_collect)

    p = sub.add_parser("train", help="train a liquid segmenter (PourIt!, plain CAM, AFA-style, supervised)",
                       formatter_class=fmt)
    p.add_argument("--method", default=None,
                   help="the training method of one stage: " + ", ".join(METHODS)
                   + " (default: the --config's method, else pourit; with --resume: the run's). "
                   "A shipped model's every stage: pourit reproduce MODEL")
    p.add_argument("--config", type=Path, default=None,
                   help=f"training config (JSON) (default: {DEFAULT_CONFIG.name}; with --resume: the run's)")
    p.add_argument("--data", type=Path, default=None,
                   help="dataset made by `pourit collect` (default: data/pourit_sim; with --resume: the run's)")
    p.add_argument("--out", type=Path, default=None,
                   help="run folder: model.pt, config.json, log.jsonl (default: runs/pourit)")
    p.add_argument("--overwrite", action="store_true", help="replace a run already in --out (else refused)")
    p.add_argument("--resume", type=Path, default=None, metavar="DIR",
                   help="continue the interrupted run in DIR from its last saved state (same result as uninterrupted)")
    p.add_argument("--save-every", type=int, default=None,
                   help="iterations between resumable states (DIR/resume.pt) (default: 200; with --resume: the run's)")
    p.add_argument("--seed", type=int, default=None, help="seed (default: the config's)")
    p.add_argument("--iterations", type=int, default=None, help="iterations (default: the config's)")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: the config's)")
    p.add_argument("--device", default=None, help="cpu or cuda (default: the config's)")
    p.add_argument("--stop-at", type=int, default=None,
                   help="end after N iterations of the schedule and write OUT/state.pt: a shared cls-only warm-up")
    p.add_argument("--init", type=Path, default=None, help="branch from a warm-up's state.pt (same config)")
    p.add_argument("--teacher", type=Path, default=None, metavar="MODEL_PT",
                   help="stage 2 (methods pourit_st, cam_st): the stage-1 model.pt whose CAMs give the pseudo labels "
                        "(default: the config's teacher_checkpoint)")
    p.add_argument("--contrast-weight", type=float, default=None,
                   help="weight of L_pos and L_neg (default: the config's; the paper uses 1)")
    p.add_argument("--no-pos", action="store_true", help="ablation: drop L_pos")
    p.add_argument("--no-neg", action="store_true", help="ablation: drop L_neg")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("pick", help="pick one of several seeds' runs of one recipe by validation mIoU "
                       "(stage-1 restarts)", formatter_class=fmt)
    p.add_argument("runs", type=Path, nargs="+", metavar="RUN", help="run folders (select best_validation)")
    only = p.add_mutually_exclusive_group()
    only.add_argument("--path-only", action="store_true",
                      help="print only the picked model.pt (for --teacher \"$(pourit pick ... --path-only)\")")
    only.add_argument("--seed-only", action="store_true",
                      help="print only the picked run's seed (a branch from a picked warm-up trains with it)")
    p.set_defaults(func=cmd_pick)

    from perception.registry import learned_models

    p = sub.add_parser("reproduce", help="train a shipped model's every stage from its recipe "
                       "(perception/recipes/MODEL.json), resuming where it stopped", formatter_class=fmt)
    p.add_argument("model", metavar="MODEL",
                   help="a learned model: " + ", ".join(learned_models()))
    p.add_argument("--seed", type=int, default=None, help="the recipe's seed S (default: the seed that ships)")
    p.add_argument("--data", type=Path, default=None,
                   help="dataset made by `pourit collect` (default: data/pourit_sim; a resumed stage: its run's)")
    p.add_argument("--runs", type=Path, default=Path("runs"),
                   help="where the stages' run folders go: RUNS/MODEL_sS/STAGE/, and the model RUNS/MODEL_sS/model.pt")
    p.add_argument("--dry-run", action="store_true",
                   help="print each stage and its pourit train / pourit pick command; train nothing")
    p.add_argument("--overwrite", action="store_true",
                   help="train every stage again, replacing its run (else a finished stage is skipped)")
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser("dataset", help="check a dataset or draw its contact sheets", formatter_class=fmt)
    p.add_argument("action", choices=("check", "sheet"), help="check: verify every file; sheet: one PNG grid per split")
    p.add_argument("dir", type=Path, help="dataset directory (made by pourit collect)")
    p.add_argument("--out", type=Path, default=None, help="sheet: output folder (default DIR/contact_sheets)")
    p.add_argument("--n", type=int, default=48, help="sheet: samples per split")
    p.add_argument("--seed", type=int, default=0, help="sheet: which random samples")
    p.set_defaults(func=cmd_dataset)
    return parser


def _new_folders(args: argparse.Namespace) -> list[Path]:
    """The output folders (and their parents) that the command may make and that do not exist yet."""
    paths = [v for k in ("out", "json", "video", "runs") if isinstance(v := getattr(args, k, None), Path)]
    if args.command == "train" and args.out is None and args.resume is None:
        paths.append(Path("runs/pourit"))
    new = []
    for path in paths:
        path = path.absolute()
        with contextlib.suppress(OSError):
            while path != path.parent and not path.exists() and not path.is_symlink():
                new.append(path)
                path = path.parent
    return new


def _remove_empty(folders: list[Path]) -> None:
    """Remove those of ``folders`` that are now empty folders, deepest first: what a failed command made."""
    for folder in sorted(set(folders), key=lambda p: len(p.parts), reverse=True):
        with contextlib.suppress(OSError):
            if folder.is_dir() and not folder.is_symlink() and not any(folder.iterdir()):
                folder.rmdir()


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    new = _new_folders(args)
    _TERMINATED.clear()
    on_main_thread = threading.current_thread() is threading.main_thread()  # only there can a handler be set
    previous = signal.signal(signal.SIGTERM, _on_sigterm) if on_main_thread else None
    code = 2
    try:
        code = _run(args)
        return code
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        if code not in (0, 1):  # refused, failed, interrupted: a folder made for the output and left empty goes
            _remove_empty(new)


def _run(args: argparse.Namespace) -> int:
    if getattr(args, "episodes", 1) < 1:
        print(f"pourit: error: --episodes must be >= 1, got {args.episodes}", file=sys.stderr)
        return 2
    if getattr(args, "workers", 1) < 1:
        print(f"pourit: error: --workers must be >= 1, got {args.workers}", file=sys.stderr)
        return 2
    if isinstance(getattr(args, "seed", None), int) and args.seed < 0:  # Gymnasium takes seeds >= 0 only
        print(f"pourit: error: --seed must be >= 0, got {args.seed}", file=sys.stderr)
        return 2
    try:
        return args.func(args)
    except (UserError, ValueError, OSError) as exc:  # OSError: a disk full or a folder gone while writing
        print(f"pourit: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:  # Ctrl-C: outputs are written whole or not at all, so nothing half-written remains
        if isinstance(exc, Terminated) or _TERMINATED.is_set():  # SIGTERM: the same, its own status
            print(f"pourit {args.command}: terminated", file=sys.stderr)
            return 143
        print(f"pourit {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
