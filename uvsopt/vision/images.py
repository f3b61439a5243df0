"""Checks and conversions of camera images shared by the vision front end."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from uvsopt.errors import InputError, InputTypeError

Image = NDArray[np.uint8]
Colour = tuple[int, int, int]


def check_colour(value: Any, name: str) -> Colour:
    """A (B, G, R) colour of three ints in [0, 255]."""
    ok = (
        isinstance(value, (tuple, list))
        and len(value) == 3
        and all(isinstance(c, (int, np.integer)) and not isinstance(c, bool) for c in value)
    )
    if not ok:
        raise InputTypeError(f"{name} must be a (B, G, R) tuple of three ints, got {value!r}")
    if not all(0 <= int(c) <= 255 for c in value):
        raise InputError(f"{name} channels must lie in [0, 255], got {tuple(value)!r}")
    return (int(value[0]), int(value[1]), int(value[2]))


def check_image(image: Any, name: str = "image") -> Image:
    """A BGR image (H, W, 3) uint8, C-contiguous."""
    if not isinstance(image, np.ndarray):
        raise InputTypeError(
            f"{name} must be a numpy array of shape (H, W, 3), dtype uint8, got "
            f"{type(image).__name__}"
        )
    if image.ndim != 3 or image.shape[2] != 3:
        raise InputError(f"{name} must have shape (H, W, 3) (BGR), got shape {image.shape}")
    if image.dtype != np.uint8:
        raise InputTypeError(f"{name} must have dtype uint8, got {image.dtype}")
    return np.ascontiguousarray(image)


def as_grey(image: Any, name: str = "image") -> Image:
    """The grey image (H, W) uint8 of a BGR (H, W, 3) or grey (H, W) uint8 image."""
    if isinstance(image, np.ndarray) and image.ndim == 2:
        if image.dtype != np.uint8:
            raise InputTypeError(f"{name} must have dtype uint8, got {image.dtype}")
        return np.ascontiguousarray(image)
    if isinstance(image, np.ndarray) and image.ndim == 3 and image.shape[2] == 1:
        return as_grey(image[..., 0], name)
    return np.asarray(cv2.cvtColor(check_image(image, name), cv2.COLOR_BGR2GRAY), np.uint8)
