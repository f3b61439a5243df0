"""Faults on rendered camera frames: covering, a look-alike tag, noise, blur, exposure, drops.

The simulator's side of the fault campaign's pixel runs (:mod:`uvsopt.runners.faults`): a
:class:`ImageFaultLayer` sits between the renderer and the robot's tracker in
:class:`uvsopt.sim.pixels.PixelWorld` and changes each frame before it is tracked, so the
tracker and the controller run unchanged and see only the damaged image. Where a fault needs to
know where a tag is (covering one, copying one), it uses the true projection of the tag's
corners -- simulator data, never shown to the decision side.

==================  ==========================================================================
``cover=n``         for ``n`` frames from the fault's start, a grey disc covers one corner of
                    one target tag (a finger, a cable): the tag cannot be decoded and the flow
                    loses or drags that corner
``distractor=n``    for ``n`` frames, a copy of one target tag (same code) is pasted into the
                    frame one and a half tag widths beside it: a look-alike the tracker must not
                    take
``image_noise=x``   Gaussian noise of ``x`` grey levels on every pixel of every frame
``blur=x``          every frame blurred by a Gaussian of ``x`` px (standard deviation)
``exposure=g``      from the fault's start on, the intensities times ``g`` (saturating at 255):
                    a light switched off (g < 1) or a sensor overexposed (g > 1)
``image_drop=r``    each frame lost with probability ``r``: the camera hands over its last
                    frame again (the tracker sees no motion)
==================  ==========================================================================
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_rng
from uvsopt.errors import InputError

__all__ = ["IMAGE_FAULTS", "ImageFaultLayer"]

Array = NDArray[np.float64]
Image = NDArray[np.uint8]

#: Image fault kinds and what their value is.
IMAGE_FAULTS: dict[str, str] = {
    "cover": "frames",
    "distractor": "frames",
    "image_noise": "grey levels",
    "blur": "px",
    "exposure": "gain",
    "image_drop": "rate",
}


@dataclass
class ImageFaultLayer:
    """Applies one image fault to the frames of a run (frame 0: the run's first reading).

    Parameters
    ----------
    kind : str
        A key of :data:`IMAGE_FAULTS`.
    value : float
        Its value (frames, grey levels, px, gain or rate).
    start : int
        First faulted frame of ``cover``, ``distractor`` and ``exposure``.
    point : int
        The target tag covered or copied.
    rng : Generator, int seed or None
        The fault's own random numbers.

    Attributes
    ----------
    frames : int
        Frames seen so far.
    faulted_frames : int
        Frames the fault changed.
    """

    kind: str
    value: float
    start: int = 5
    point: int = 0
    rng: np.random.Generator | int | None = None

    def __post_init__(self) -> None:
        if self.kind not in IMAGE_FAULTS:
            raise InputError(f"kind must be one of {list(IMAGE_FAULTS)}, got {self.kind!r}")
        if not np.isfinite(self.value) or self.value < 0:
            raise InputError(f"value must be a finite number >= 0, got {self.value!r}")
        if self.kind == "image_drop" and not self.value < 1:
            raise InputError(f"value of image_drop is a rate in [0, 1), got {self.value!r}")
        self._rng = as_rng(self.rng)
        self.frames = 0
        self.faulted_frames = 0
        self._last: Image | None = None

    def _active(self) -> bool:
        return self.start <= self.frames < self.start + int(self.value)

    def apply(self, image: Image, tag_corners: Array) -> Image:
        """The frame the tracker gets (H, W, 3) uint8 instead of ``image``.

        Parameters
        ----------
        image : ndarray (H, W, 3) uint8
            The rendered frame.
        tag_corners : ndarray (n, 4, 2)
            The true projections of every target tag's outer corners (simulator data).
        """
        out, kind, changed = image, self.kind, False
        rng = self._rng
        if kind == "cover" and self._active():
            out = image.copy()
            c = tag_corners[self.point]
            side = float(np.linalg.norm(c[1] - c[0]))
            if np.isfinite(side):
                # a disc over the tag's top-right corner, reaching a quarter of the way in
                centre = c[1] + 0.1 * (c[1] - c[3])
                cv2.circle(out, _px(centre), max(int(round(0.35 * side)), 2), (90, 90, 90),
                           -1, cv2.LINE_AA)
                changed = True
        elif kind == "distractor" and self._active():
            c = tag_corners[self.point]
            shift = 1.5 * (c[1] - c[0])
            if np.isfinite(shift).all():
                out = image.copy()
                src = (c - 0.25 * (c.mean(axis=0) - c)).astype(np.float32)  # with its margin
                H = cv2.getPerspectiveTransform(src, (src + shift).astype(np.float32))
                h, w = image.shape[:2]
                warped = cv2.warpPerspective(image, H, (w, h))
                mask = np.zeros((h, w), np.uint8)
                cv2.fillConvexPoly(mask, np.round(src + shift).astype(np.int32), 255)
                out[mask > 0] = warped[mask > 0]
                changed = True
        elif kind == "image_noise" and self.value > 0:
            noise = rng.normal(0.0, self.value, image.shape)
            out = np.clip(np.rint(image + noise), 0, 255).astype(np.uint8)
            changed = True
        elif kind == "blur" and self.value > 0:
            out = cv2.GaussianBlur(image, (0, 0), self.value)
            changed = True
        elif kind == "exposure" and self.frames >= self.start and self.value != 1:
            out = np.clip(np.rint(image * self.value), 0, 255).astype(np.uint8)
            changed = True
        elif kind == "image_drop" and self._last is not None and rng.random() < self.value:
            out = self._last
            changed = True
        self._last = out
        self.frames += 1
        self.faulted_frames += int(changed)
        return out


def _px(p: Array) -> tuple[int, int]:
    return int(round(float(p[0]))), int(round(float(p[1])))
