"""Tests of the faults on rendered frames (uvsopt.sim.image_faults): each does what it says."""

from __future__ import annotations

import numpy as np
import pytest

from uvsopt.errors import InputError
from uvsopt.sim.image_faults import IMAGE_FAULTS, ImageFaultLayer
from uvsopt.sim.markers import tag_bitmap
from uvsopt.vision.tags import detect_tag_list

X0, Y0, SIDE = 100, 80, 64


def tag_frame(tag_id: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """A white 240 x 320 BGR frame with one tag, and the tag's outer corners (1, 4, 2)."""
    img = np.full((240, 320), 255, np.uint8)
    img[Y0:Y0 + SIDE, X0:X0 + SIDE] = tag_bitmap(tag_id, SIDE // 8)
    lo, hi = -0.5, SIDE - 0.5
    corners = np.array([[[X0 + lo, Y0 + lo], [X0 + hi, Y0 + lo], [X0 + hi, Y0 + hi],
                         [X0 + lo, Y0 + hi]]])
    return np.repeat(img[:, :, None], 3, axis=2), corners


def run(layer: ImageFaultLayer, frames: list[np.ndarray], corners: np.ndarray) -> list:
    return [layer.apply(f, corners) for f in frames]


def test_the_synthetic_tag_is_detected_at_its_corners():
    img, corners = tag_frame()
    found = detect_tag_list(img)
    assert [d.tag_id for d in found] == [3]
    np.testing.assert_allclose(found[0].corners, corners[0], atol=0.5)


def test_cover_hides_the_tag_for_exactly_n_frames_from_the_start():
    img, corners = tag_frame()
    layer = ImageFaultLayer("cover", 3, start=2)
    out = run(layer, [img] * 7, corners)
    seen = [any(d.tag_id == 3 for d in detect_tag_list(f)) for f in out]
    assert seen == [True, True, False, False, False, True, True]
    assert layer.faulted_frames == 3
    # only the corner's neighbourhood changes: the far (bottom-left) half of the tag is intact
    changed = np.any(out[2] != img, axis=2)
    ys, xs = np.nonzero(changed)
    assert xs.min() > X0 + SIDE // 2 and ys.max() < Y0 + SIDE // 2


def test_distractor_adds_a_look_alike_one_and_a_half_tags_to_the_side():
    img, corners = tag_frame()
    out = ImageFaultLayer("distractor", 5, start=0).apply(img, corners)
    found = sorted(detect_tag_list(out), key=lambda d: d.corners[0, 0])
    assert [d.tag_id for d in found] == [3, 3]
    np.testing.assert_allclose(found[0].corners, corners[0], atol=0.5)
    np.testing.assert_allclose(found[1].corners, corners[0] + [1.5 * SIDE, 0.0], atol=0.7)


def test_image_noise_has_the_stated_standard_deviation():
    grey = np.full((200, 200, 3), 128, np.uint8)
    out = ImageFaultLayer("image_noise", 8.0, rng=0).apply(grey, np.full((1, 4, 2), np.nan))
    diff = out.astype(float) - 128.0
    assert abs(diff.mean()) < 0.1
    assert diff.std() == pytest.approx(8.0, rel=0.03)


def test_blur_widens_an_edge_and_keeps_the_mean_intensity():
    img = np.zeros((100, 100, 3), np.uint8)
    img[:, 50:] = 200
    out = ImageFaultLayer("blur", 2.0).apply(img, np.full((1, 4, 2), np.nan))
    row = out[50, :, 0].astype(float)
    # a sigma-2 Gaussian: the 10-90 % rise of a step is 2 * 1.2816 * sigma = 5.1 px wide
    rising = np.count_nonzero((row > 20) & (row < 180))
    assert 4 <= rising <= 7
    assert out[:, 5:95].mean() == pytest.approx(img[:, 5:95].mean(), abs=0.5)


def test_exposure_scales_the_intensities_from_the_start_and_saturates():
    img = np.full((10, 10, 3), 100, np.uint8)
    img[:, 5:] = 200
    dark = run(ImageFaultLayer("exposure", 0.4, start=1), [img] * 3, np.full((1, 4, 2), np.nan))
    assert np.array_equal(dark[0], img)
    assert set(np.unique(dark[2])) == {40, 80}
    bright = ImageFaultLayer("exposure", 2.0, start=0).apply(img, np.full((1, 4, 2), np.nan))
    assert set(np.unique(bright)) == {200, 255}


def test_image_drop_repeats_the_last_frame_at_the_stated_rate():
    frames = [np.full((4, 4, 3), i % 256, np.uint8) for i in range(2000)]
    layer = ImageFaultLayer("image_drop", 0.2, rng=1)
    out = run(layer, frames, np.full((1, 4, 2), np.nan))
    assert np.array_equal(out[0], frames[0])  # nothing to repeat before the first frame
    repeated = sum(not np.array_equal(o, f) for o, f in zip(out, frames, strict=True))
    assert repeated == layer.faulted_frames
    assert repeated / len(frames) == pytest.approx(0.2, abs=0.03)
    # a dropped frame is the previous frame handed over again
    k = next(i for i in range(1, len(out)) if not np.array_equal(out[i], frames[i]))
    assert np.array_equal(out[k], out[k - 1])


@pytest.mark.parametrize("kind, value, match", [
    ("smudge", 1.0, "kind must be one of"),
    ("blur", -1.0, "value must be a finite number >= 0"),
    ("image_drop", 1.0, "rate in"),
])
def test_bad_faults_are_refused_by_name(kind, value, match):
    with pytest.raises(InputError, match=match):
        ImageFaultLayer(kind, value)


def test_every_image_fault_kind_is_handled():
    img, corners = tag_frame()
    for kind in IMAGE_FAULTS:
        value = {"image_drop": 0.5, "exposure": 0.5}.get(kind, 2.0)
        layer = ImageFaultLayer(kind, value, start=0, rng=0)
        run(layer, [img, np.roll(img, 1, axis=1)] * 3, corners)
        assert layer.faulted_frames > 0, kind
