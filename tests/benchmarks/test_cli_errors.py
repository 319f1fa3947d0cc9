"""The command line under user mistakes and Ctrl-C: one line on stderr, exit 2 (130 for Ctrl-C), output paths
checked before the work, nothing half-written; the demo's progress and codec; segmentation's --split and --help."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import policies.evaluate
from benchmarks import demo, segmentation
from benchmarks.cli import main
from perception.data.datasets import LiquidSegmentationDataset
from perception.data.format import IN_PROGRESS
from perception.registry import MODELS

ROOT = Path(__file__).resolve().parents[2]


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.mark.parametrize("command", ["evaluate", "demo", "bench", "speed"])
def test_a_negative_seed_is_one_line(command, capsys):
    assert main([command, "--seed", "-5"]) == 2
    line = _one_line(capsys)
    assert "--seed" in line and "-5" in line


def test_argparse_mistakes_are_one_line(capsys):
    with pytest.raises(SystemExit) as info:
        main(["evaluate", "--episodes", "many"])
    assert info.value.code == 2
    line = _one_line(capsys)
    assert "--episodes" in line and "'many'" in line and "--help" in line


def _never_run(*args, **kwargs):
    raise AssertionError("the evaluation ran although its output cannot be written")


def test_an_unwritable_output_fails_before_the_work(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(policies.evaluate, "evaluate", _never_run)
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    for argv in (["evaluate", "--out", str(blocker / "eps.jsonl")], ["bench", "--json", str(blocker / "b.json")],
                 ["demo", "--video", str(blocker / "d.mp4")], ["evaluate", "--out", str(tmp_path)],
                 ["collect", "--out", str(blocker)], ["dataset", "sheet", str(tmp_path), "--out", str(blocker)]):
        assert main(argv) == 2, argv
        line = _one_line(capsys)
        assert str(blocker) in line or str(tmp_path) in line, line


def test_ctrl_c_is_one_line_exit_130_and_leaves_no_output(tmp_path, monkeypatch, capsys):
    def ctrl_c(*args, progress=None, **kwargs):
        progress(1)
        raise KeyboardInterrupt

    monkeypatch.setattr(policies.evaluate, "evaluate", ctrl_c)
    out = tmp_path / "eps.jsonl"
    assert main(["evaluate", "--episodes", "3", "--workers", "1", "--out", str(out)]) == 130
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.strip().splitlines()[-1] == "pourit evaluate: interrupted"  # after the bar
    assert list(tmp_path.iterdir()) == []  # neither the output nor a temporary file


def test_ctrl_c_during_collect_with_workers(tmp_path):
    """A real SIGINT to the process group (what a terminal's Ctrl-C sends): no traceback from the parent or the
    workers, exit 130, and the folder is marked half-made."""
    out = tmp_path / "ds"
    code = ("import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
            "from benchmarks.cli import main; sys.exit(main(sys.argv[1:]))")
    proc = subprocess.Popen([sys.executable, "-c", code, "collect", "--out", str(out), "--workers", "2",
                             "--train", "40", "--test-seen", "40", "--test-unseen", "40", "--validation", "40"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    deadline = time.time() + 60
    while not (out / IN_PROGRESS).exists() and time.time() < deadline:
        time.sleep(0.1)
    time.sleep(1.5)  # the workers are busy with their first episodes
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and err.strip().splitlines()[-1] == "pourit collect: interrupted"
    assert (out / IN_PROGRESS).is_file() and not (out / "dataset.json").exists()


def test_ctrl_c_during_evaluate_with_workers(tmp_path):
    """The same for evaluation's worker pool: the workers end silently, the parent says it in one line."""
    out = tmp_path / "eps.jsonl"
    code = ("import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
            "from benchmarks.cli import main; sys.exit(main(sys.argv[1:]))")
    proc = subprocess.Popen([sys.executable, "-c", code, "evaluate", "--policy", "pose-only", "--episodes", "40",
                             "--workers", "2", "--out", str(out)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    time.sleep(8.0)  # the workers have started and are inside their first episodes
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and err.strip().splitlines()[-1] == "pourit evaluate: interrupted", err
    assert list(tmp_path.iterdir()) == []


class _FakeWriter:
    """cv2.VideoWriter with only some codecs available."""

    available: tuple[str, ...] = ()

    def __init__(self, path, fourcc, fps, size):
        self.path, self.open = path, fourcc in [demo.cv2.VideoWriter_fourcc(*c) for c in self.available]

    def isOpened(self):  # noqa: N802 (OpenCV's name)
        return self.open

    def write(self, frame):
        Path(self.path).write_bytes(b"frames")

    def release(self):
        pass


@pytest.mark.parametrize("available, codec, note", [(("avc1", "mp4v"), "avc1", False), (("mp4v",), "mp4v", True)])
def test_demo_prefers_h264_and_says_when_it_falls_back(tmp_path, monkeypatch, capsys, available, codec, note):
    import numpy as np

    monkeypatch.setattr(_FakeWriter, "available", available)
    monkeypatch.setattr(demo.cv2, "VideoWriter", _FakeWriter)
    assert demo.write_video([np.zeros((8, 8, 3), np.uint8)], tmp_path / "d.mp4") == codec
    assert ("mp4v" in capsys.readouterr().err) == note
    assert [p.name for p in tmp_path.iterdir()] == ["d.mp4"]  # renamed from its temporary name


def test_demo_reports_progress_per_step(tmp_path):
    steps = []
    path = demo.record_demo("PourIt/PourStatic-v0", tmp_path / "d.png", policy="pose-only", perception="oracle",
                            progress=steps.append, max_steps=3)
    assert steps == [1, 1, 1] and path.is_file()


def test_segmentation_scores_one_split_and_lists_the_methods(small_dataset, capsys):
    res = segmentation.main(["--dataset", str(small_dataset), "--split", "test_unseen", "--methods", "flow",
                             "--limit", "2"])
    assert res["splits"] == ["test_unseen"] and set(res["rows"]["flow"]) >= {"test_unseen"}
    assert "test_seen" not in res["rows"]["flow"] and "| test_unseen |" in capsys.readouterr().out
    ds = LiquidSegmentationDataset(small_dataset, "test_unseen")
    wet = sum(bool((np.asarray(ds[i]["mask"]) == 1).any()) for i in range(1, 4))  # frame 0 is not timed
    row = segmentation.main(["--dataset", str(small_dataset), "--split", "test_unseen", "--methods", "flow",
                             "--limit", "4"])["rows"]["flow"]
    assert row["frames_timed"] == 3 and row["liquid_frames_timed"] == wet
    assert (row["perception_ms_liquid"] is None) == (wet == 0)
    capsys.readouterr()
    with pytest.raises(SystemExit):
        segmentation.main(["--help"])
    help_text = capsys.readouterr().out
    for name, model in ((k, m) for k, m in MODELS.items() if m.kind != "builtin"):
        assert name in help_text and model.label in help_text
    with pytest.raises(SystemExit):
        segmentation.main(["--methods", "magic"])
    assert "magic" in capsys.readouterr().err


def test_segmentation_reads_a_split_from_another_root(small_dataset, tmp_path, capsys):
    """--data-for SPLIT=ROOT scores that split from ROOT (test splits collected again): the same cell as scoring
    ROOT directly, the other splits from --dataset, every root named in the JSON and its rendered table."""
    from benchmarks.report import _segmentation_block

    empty = tmp_path / "no_such_dataset"
    res = segmentation.main(["--dataset", str(empty), "--data-for", f"test_unseen={small_dataset}",
                             "--split", "test_unseen", "--methods", "flow", "--limit", "3"])
    direct = segmentation.main(["--dataset", str(small_dataset), "--split", "test_unseen", "--methods", "flow",
                                "--limit", "3"])
    assert res["rows"]["flow"]["test_unseen"] == direct["rows"]["flow"]["test_unseen"]
    assert res["data"] == {"test_unseen": str(small_dataset)}
    both = segmentation.main(["--dataset", str(small_dataset), "--data-for", f"test_seen={small_dataset}",
                              "--split", "test_seen", "test_unseen", "--methods", "flow", "--limit", "2"])
    assert f"dataset `{small_dataset}`" in _segmentation_block(both)
    mixed = dict(both, data={"test_seen": "data/a", "test_unseen": "data/b"})
    assert "datasets: test_seen `data/a`, test_unseen `data/b`" in _segmentation_block(mixed)
    capsys.readouterr()
    for bad in ("validation=data/x", "test_unseen", "test_unseen="):
        with pytest.raises(SystemExit):
            segmentation.main(["--split", "test_unseen", "--methods", "flow", "--data-for", bad])
        err = capsys.readouterr().err
        assert "--data-for" in err and repr(bad) in err
