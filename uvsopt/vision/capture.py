"""A camera for the servo loop that reads frames from any ``cv2.VideoCapture`` source.

A video file, an image sequence pattern (``frame_%04d.png``) or a device index: the same loop
code drives a recorded run or a webcam. Each ``read_features`` grabs the next frame and runs the
tracker on it; the loop's ``Camera`` protocol asks for nothing more.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from uvsopt.errors import InputError, InputTypeError
from uvsopt.vision.tracker import FeatureTracker

__all__ = ["VideoCamera"]

Array = NDArray[np.float64]


class VideoCamera:
    """Frames from a ``cv2.VideoCapture`` source, tracked into features (the loop's Camera).

    Parameters
    ----------
    source : str, Path or int
        A video file, an image-sequence pattern, or a device index (0: the first webcam).
    tracker : FeatureTracker
        Turns each frame into s (M,).

    Attributes
    ----------
    frame_ : ndarray (H, W, 3) uint8 or None
        The last frame read.
    n_frames_ : int
        Frames read so far.
    exhausted_ : bool
        True once the source has no more frames (every later reading is all NaN).
    """

    def __init__(self, source: str | Path | int, tracker: FeatureTracker) -> None:
        if isinstance(source, bool) or not isinstance(source, (str, Path, int)):
            raise InputTypeError(
                f"source must be a file path or a device index, got {type(source).__name__}"
            )
        if not isinstance(tracker, FeatureTracker):
            raise InputTypeError(
                f"tracker must have n_features and track(image), got {type(tracker).__name__}"
            )
        arg = str(source) if isinstance(source, Path) else source
        self._cap = cv2.VideoCapture(arg)
        if not self._cap.isOpened():
            raise InputError(f"source {source!r} could not be opened by cv2.VideoCapture")
        self.source = source
        self.tracker = tracker
        self.frame_: NDArray[np.uint8] | None = None
        self.n_frames_ = 0
        self.exhausted_ = False

    def read_frame(self) -> NDArray[np.uint8] | None:
        """The next frame (H, W, 3) uint8, or None when the source has no more."""
        if self.exhausted_:
            return None
        ok, frame = self._cap.read()
        if not ok or frame is None:
            self.exhausted_ = True
            return None
        self.frame_ = np.asarray(frame, np.uint8)
        self.n_frames_ += 1
        return self.frame_

    def read_features(self) -> Array:
        """The features s (M,) of the next frame; all NaN once the source is exhausted."""
        frame = self.read_frame()
        if frame is None:
            return np.full(self.tracker.n_features, np.nan)
        return np.asarray(self.tracker.track(frame), float)

    def close(self) -> None:
        """Release the capture device or file."""
        self._cap.release()

    def __enter__(self) -> VideoCamera:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
