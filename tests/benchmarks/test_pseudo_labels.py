"""benchmarks/pseudo_labels.py: the band's three-way split of the true liquid pixels, and the script end to end."""

from __future__ import annotations

import json

import pytest
import torch

from benchmarks.pseudo_labels import band_report, main
from perception.registry import shipped_checkpoint


def test_the_band_splits_the_true_liquid_into_liquid_ignored_and_background():
    refined = torch.tensor([[[0.9, 0.5, 0.1, 0.9]]])  # liquid, ignored, background, a false liquid label
    truth = torch.tensor([[[True, True, True, False]]])
    r = band_report(refined, truth, low=0.35, high=0.55)
    assert r["liquid_recall"] == pytest.approx(100 / 3) and r["liquid_ignored"] == pytest.approx(100 / 3)
    assert r["liquid_as_background"] == pytest.approx(100 / 3) and r["precision"] == pytest.approx(50.0)
    assert r["liquid_iou"] == pytest.approx(25.0)
    assert band_report(refined, truth, 0.05, 0.95)["liquid_as_background"] == 0.0


def test_the_script_measures_a_shipped_cam_model_on_validation(small_dataset, tmp_path, capsys):
    out = tmp_path / "pl.json"
    res = main(["--teacher", str(shipped_checkpoint("cam")), "--dataset", str(small_dataset), "--band", "0.35", "0.55",
                "--json", str(out)])
    assert res["split"] == "validation" and res["positives"] > 0 and len(res["bands"]) == 1
    for r in res["thresholds"] + res["bands"]:
        assert r["liquid_recall"] + r["liquid_ignored"] + r["liquid_as_background"] == pytest.approx(100.0)
    assert json.loads(out.read_text())["bands"][0]["high"] == 0.55
    assert "true liquid pixels" in capsys.readouterr().out
    with pytest.raises(ValueError, match="is a 'supervised' model"):
        main(["--teacher", str(shipped_checkpoint("supervised")), "--dataset", str(small_dataset)])


def test_the_script_refines_as_the_student_config_would(small_dataset):
    args = ["--teacher", str(shipped_checkpoint("cam")), "--dataset", str(small_dataset), "--band", "0.15", "0.45"]
    default = main(args)
    tight = main(args + ["--par-colour-scale", "0.15", "--par-resolution", "1.0"])
    assert (tight["par_colour_scale"], tight["par_resolution"]) == (0.15, 1.0)
    assert (default["par_colour_scale"], default["par_resolution"]) == (0.3, 0.5)
    assert tight["bands"] != default["bands"]
    with pytest.raises(SystemExit):
        main(args + ["--par-colour-scale", "0"])


def test_the_source_body_is_background_as_the_student_config_would_label_it(small_dataset):
    """--body-background: the bands are of the map with each positive's estimated source body set to 0 (as a student
    with body_background labels it), and the plain map's false liquid is counted inside and outside the body."""
    from benchmarks.pseudo_labels import false_liquid_report, load_cam_model, positive_bodies, positive_maps

    teacher = load_cam_model(shipped_checkpoint("cam"))
    plain, truth = positive_maps(teacher, small_dataset, "validation")
    bodies = positive_bodies(teacher, small_dataset, "validation", 1.1)
    assert bodies.shape == plain.shape and bodies.any() and (plain[bodies] > 0).any()
    report = false_liquid_report(plain, truth, bodies, threshold=0.0)  # every non-liquid pixel is false at 0
    assert report["false_liquid_per_frame"] == int((~truth).sum()) / len(truth)
    assert report["inside_body"] == pytest.approx(100 * int((bodies & ~truth).sum()) / int((~truth).sum()))
    res = main(["--teacher", str(shipped_checkpoint("cam")), "--dataset", str(small_dataset), "--band", "0.1", "0.3",
                "--body-background", "1.1"])
    assert res["body_background"] == 1.1 and res["false_liquid_without_body_background"]["threshold"] == 0.5
    masked = plain.masked_fill(bodies, 0.0)  # the bands are of the map with the body background
    assert res["bands"][0] == band_report(masked, truth, 0.1, 0.3)
    with pytest.raises(SystemExit):
        main(["--teacher", str(shipped_checkpoint("cam")), "--dataset", str(small_dataset), "--body-background", "-1"])
