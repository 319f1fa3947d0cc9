"""benchmarks/cam_placement.py: a CAM on the stream, beside it, or flat; and the script end to end."""

from __future__ import annotations

import json

import pytest
import torch

from benchmarks.cam_placement import main, placement
from perception.registry import shipped_checkpoint


def _stream() -> torch.Tensor:
    truth = torch.zeros(3, 32, 32, dtype=torch.bool)
    truth[:, 8:24, 14:17] = True  # a vertical stream three pixels wide
    return truth


def test_a_cam_on_the_stream_beside_it_and_a_flat_one():
    truth = _stream()
    on = placement(truth.float(), truth)
    assert on["on_stream"] == pytest.approx(100.0) and on["dy"] == pytest.approx(0.0) and on["dx"] == pytest.approx(0.0)
    beside = placement(truth.float().roll(-10, dims=-1), truth)  # 10 px to the left: the collapsed seeds' failure
    assert beside["on_stream"] == 0.0 and beside["dx"] == pytest.approx(-10.0) and beside["dy"] == pytest.approx(0.0)
    above = placement(truth.float().roll(-6, dims=-2), truth)  # toward the mouth: part of it still on the stream
    assert 0 < above["on_stream"] < 100 and above["dy"] == pytest.approx(-6.0)
    cams = truth.float().clone()
    cams[1] = 0
    mixed = placement(cams, truth)
    assert mixed["flat"] == 1 and mixed["frames"] == 3 and mixed["on_stream"] == pytest.approx(100.0)
    with pytest.raises(ValueError, match="one shape"):
        placement(cams[:, :16], truth)


def test_the_script_measures_a_shipped_cam_model(small_dataset, tmp_path, capsys):
    out = tmp_path / "placement.json"
    rows = main([str(shipped_checkpoint("cam")), "--dataset", str(small_dataset), "--json", str(out)])
    assert len(rows) == 1 and rows[0]["split"] == "validation" and rows[0]["frames"] > 0
    assert 0.0 <= rows[0]["on_stream"] <= 100.0
    assert json.loads(out.read_text())[0]["checkpoint"] == str(shipped_checkpoint("cam"))
    assert "CAM placement on validation" in capsys.readouterr().out
    with pytest.raises(ValueError, match="checkpoint .*is a 'supervised' model"):
        main([str(shipped_checkpoint("supervised")), "--dataset", str(small_dataset)])
