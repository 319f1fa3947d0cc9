"""The SAR-Net-style pose stub: its noise model, its base-anchored size error and its update rate."""

import numpy as np
import pytest

from pourit_gym.pose_stub import BODY_TO_NOCS, EXACT, ObjectError, PoseEstimatorStub, PoseNoise


def _stub(names=("cup",), **noise):
    stub = PoseEstimatorStub(PoseNoise(**noise))
    stub.reset(np.random.default_rng(0), names)
    return stub


def test_zero_noise_returns_the_truth_in_nocs_axes():
    stub = PoseEstimatorStub(PoseNoise.exact())
    stub.reset(np.random.default_rng(0), ("cup",))
    est = stub.observe("cup", 0.0, np.array([0.5, 0.0, 0.1]), np.eye(3), np.array([0.1, 0.08]))
    np.testing.assert_allclose(est.position, [0.5, 0.0, 0.1])
    np.testing.assert_allclose(est.rotation, BODY_TO_NOCS)
    np.testing.assert_allclose(est.rotation[:, 1], [0, 0, 1])  # y = symmetry axis = up
    np.testing.assert_allclose(est.size, [0.1, 0.08])


@pytest.mark.parametrize("tilt", [0.0, 1.2])
def test_a_base_anchored_size_error_moves_the_lip_by_one_minus_s_times_h(tilt):
    s, height = 0.8, 0.12
    stub = _stub(("source",), translation_std=0, rotation_std_deg=0,
                 source=ObjectError(bias_std=(0, 0, 0), size_mean=s, size_std=0.0, size_range=(0.6, 1.2)))
    c, sn = np.cos(tilt), np.sin(tilt)
    body = np.array([[1, 0, 0], [0, c, -sn], [0, sn, c]])  # tilted about x: the axis (body z) leans
    centre = np.array([0.5, 0.1, 0.3])
    est = stub.observe("source", 0.0, centre, body, np.array([height, 0.07]))
    axis = body[:, 2]
    true_lip, true_base = centre + axis * height / 2, centre - axis * height / 2
    est_axis = est.rotation[:, 1]
    est_lip, est_base = est.position + est_axis * est.size[0] / 2, est.position - est_axis * est.size[0] / 2
    np.testing.assert_allclose(est_base, true_base, atol=1e-12)  # the box grows from the base
    np.testing.assert_allclose(true_lip - est_lip, axis * (1 - s) * height, atol=1e-12)
    assert est.size[0] == pytest.approx(s * height)


def test_the_default_source_errs_like_a_transparent_container_and_the_target_stays_close():
    noise = PoseNoise()
    scales = []
    for seed in range(400):
        stub = PoseEstimatorStub(noise)
        stub.reset(np.random.default_rng(seed), ("source", "target"))
        scales.append((stub.size_scale("source"), stub.size_scale("target")))
    src, tgt = np.array(scales).T
    assert src.mean() == pytest.approx(0.85, abs=0.02) and src.std() > 0.09 and src.min() >= 0.6 and src.max() <= 1.2
    assert np.abs(tgt - 1).max() <= 0.1 and tgt.std() < 0.03
    assert max(noise.target.bias_std) <= 0.003 and noise.source.bias_std[0] <= 0.003  # unseen by any feedback


def test_noise_statistics_match_the_configuration():
    stub = _stub(translation_std=0.01, rotation_std_deg=0, update_hz=1000, other=EXACT)
    errs = np.array([stub.observe("cup", t * 1e-3, np.zeros(3), np.eye(3), np.ones(2)).position for t in range(2000)])
    assert errs.std(axis=0) == pytest.approx([0.01] * 3, rel=0.1)


def test_size_error_is_fixed_within_an_episode():
    stub = _stub(update_hz=1000, other=ObjectError(size_std=0.1))
    sizes = {tuple(stub.observe("cup", t * 1e-2, np.zeros(3), np.eye(3), np.ones(2)).size) for t in range(20)}
    assert len(sizes) == 1


def test_estimates_are_held_between_updates():
    stub = _stub(update_hz=5.0)
    a = stub.observe("cup", 0.0, np.zeros(3), np.eye(3), np.ones(2))
    b = stub.observe("cup", 0.1, np.ones(3), np.eye(3), np.ones(2))
    c = stub.observe("cup", 0.2, np.ones(3), np.eye(3), np.ones(2))
    assert b is a and c is not a
    assert np.linalg.norm(c.position - 1) < 0.05


def test_bad_noise_and_unknown_objects_raise():
    with pytest.raises(ValueError, match="update_hz"):
        PoseNoise(update_hz=0)
    with pytest.raises(ValueError, match="translation_std"):
        PoseNoise(translation_std=float("nan"))
    with pytest.raises(ValueError, match="size_mean"):
        ObjectError(size_mean=2.0, size_range=(0.6, 1.2))
    with pytest.raises(ValueError, match="bias_std"):
        ObjectError(bias_std=(0.01, -1, 0))
    with pytest.raises(ValueError, match="'mug'"):
        _stub().observe("mug", 0.0, np.zeros(3), np.eye(3), np.ones(2))


def test_the_mouth_diameter_errs_by_the_same_ratio_as_the_size():
    stub = _stub(("target",), translation_std=0, rotation_std_deg=0,
                 target=ObjectError(bias_std=(0, 0, 0), size_mean=0.9, size_std=0.0, size_range=(0.6, 1.2)))
    est = stub.observe("target", 0.0, np.zeros(3), np.eye(3), np.array([0.11, 0.092]), mouth_diameter=0.052)
    assert est.mouth_diameter == pytest.approx(0.9 * 0.052)
    np.testing.assert_allclose(est.size, [0.9 * 0.11, 0.9 * 0.092])
    assert np.isnan(_stub().observe("cup", 0.0, np.zeros(3), np.eye(3), np.ones(2)).mouth_diameter)  # not given
