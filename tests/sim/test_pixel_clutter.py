"""Tests of image-born outliers through pixels: clutter that appears in a servo's frames, image
faults on the frames, and the estimator's labels scored against the image's truth."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from uvsopt.errors import InputError
from uvsopt.scenario import load_scenario
from uvsopt.sim.image_faults import ImageFaultLayer
from uvsopt.sim.pixels import PixelSettings, outlier_labels
from uvsopt.sim.setup import build_world


@pytest.fixture(scope="module")
def world_q0():
    # the OpenCV renderer: the same scene, cheap, no GL needed
    world, q0 = build_world(load_scenario("servo_outliers_pixels", ["pixels.renderer=opencv",
                                                                   "pixels.clutter_from_step=3"]))
    return world, q0


def point_errors(world, q):
    r = world.read(q)
    return np.linalg.norm((r.s - r.s_true).reshape(-1, 2), axis=1)


def test_the_clutter_is_absent_until_the_servo_and_appears_at_its_step(world_q0):
    world, q0 = world_q0
    world.vision.reset()
    for _ in range(3):  # the memory's and the goal image's frames: no strip, no look-alike
        assert point_errors(world, q0).max() < 0.5
    world.begin_servo()
    errors = [point_errors(world, q0) for _ in range(10)]
    world.end_servo()
    # frames 0-2 clean; 3-6 the hand hides tag 1 (the strip over its corner and its look-alike
    # laid meanwhile); the tracker, looking for tag 1 again, finds the only code 1 left: the
    # look-alike, the square's bottom-middle tag 0.06 m (72 px at 0.5 m) from point 1
    assert max(e.max() for e in errors[:3]) < 0.5
    for e in errors[3:]:
        assert e[1] == pytest.approx(72.0, abs=1.0)
        assert np.all(e[[0, 2, 3]] < 0.5)
    world.vision.reset()
    assert point_errors(world, q0).max() < 0.5  # the servo is over: no clutter again


def test_without_the_hand_the_tracker_keeps_the_covered_tag(world_q0):
    # the strip alone is on the plate and moves with it: the flow keeps tag 1's corners
    world, q0 = world_q0
    other, _ = build_world(load_scenario("servo_outliers_pixels", [
        "pixels.renderer=opencv", "pixels.clutter_from_step=3", "pixels.hand=[]"]))
    other.vision.reset()
    other.begin_servo()
    errors = [point_errors(other, q0) for _ in range(8)]
    other.end_servo()
    assert max(e.max() for e in errors) < 0.5


def test_an_image_fault_reaches_the_tracker(world_q0):
    world, q0 = world_q0
    world.vision.reset()
    world.image_faults = ImageFaultLayer("cover", 5, start=0, point=2)
    try:
        r = world.read(q0)
    finally:
        world.image_faults = None
    assert np.isnan(r.s[4:6]).all()  # tag 2's corner covered: not decoded, not seen
    assert np.isfinite(r.s[[0, 1, 6, 7]]).all()


def test_clutter_from_step_must_be_a_whole_number_at_least_zero():
    with pytest.raises(InputError, match="clutter_from_step"):
        PixelSettings(clutter_from_step=-1)
    with pytest.raises(InputError, match="hand needs pixels.clutter_from_step > 0"):
        PixelSettings(hand=np.zeros((3, 3)))


def _log(s, s_true):
    return [SimpleNamespace(s=np.asarray(a, float), s_true=np.asarray(b, float))
            for a, b in zip(s, s_true, strict=True)]


def test_outlier_labels_count_true_and_labelled_points():
    truth = np.zeros((3, 4))  # two points, three steps
    s = truth.copy()
    s[0, 0] = 10.0          # step 0, point 0: 10 px off (a true outlier)
    s[1, 3] = 2.0           # step 1, point 1: 2 px off (not one)
    s[2, 2:4] = np.nan      # step 2, point 1 lost
    labelled = np.array([[True, False], [True, True], [False, True]])
    m = outlier_labels(_log(s, truth), labelled, 3.0)
    assert m["image_outliers"] == 1
    # labelled tracked points: (0, 0), (1, 0), (1, 1); the lost (2, 1) is no label
    assert m["labelled_outliers"] == 3 and m["labelled_true_outliers"] == 1
    assert m["label_precision"] == pytest.approx(1 / 3) and m["label_recall"] == 1.0
    assert m["lost_point_steps"] == 1 and m["label_steps"] == 3


def test_outlier_labels_without_outliers_or_labels_are_undefined_not_zero():
    log = _log(np.zeros((2, 4)), np.zeros((2, 4)))
    m = outlier_labels(log, np.zeros((2, 2), bool))
    assert m["label_precision"] is None and m["label_recall"] is None
    assert m["image_outliers"] == 0 and m["labelled_outliers"] == 0


def test_outlier_labels_refuse_labels_of_another_size():
    with pytest.raises(InputError, match="one column per point"):
        outlier_labels(_log(np.zeros((2, 4)), np.zeros((2, 4))), np.zeros((2, 3), bool))
