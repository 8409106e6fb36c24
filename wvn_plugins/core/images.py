"""Camera images as the stages take them: H x W x 3 uint8 RGB, resized to the configured size.

Grey (H x W or H x W x 1) becomes RGB by repeating the channel; RGBA (H x W x 4) drops
the alpha channel. Anything else is an `InputError`. Resizing uses area averaging when
shrinking and bilinear interpolation when enlarging.
"""

from __future__ import annotations

import cv2
import numpy as np

from .errors import InputError

EXPECTED_IMAGE = "an RGB image as a uint8 array H x W x 3 (grey H x W or H x W x 1 and RGBA H x W x 4 are converted)"


def as_rgb(image: object, source: str = "") -> np.ndarray:
    """`image` as H x W x 3 uint8 RGB; grey is repeated to three channels, RGBA loses its alpha."""
    name = f"image '{source}'" if source else "image"
    if not isinstance(image, np.ndarray):
        raise InputError(f"{name}: got a {type(image).__name__}; expected {EXPECTED_IMAGE}")
    shape = "x".join(map(str, image.shape)) or "scalar"
    if image.dtype != np.uint8:
        raise InputError(f"{name}: got dtype {image.dtype} (shape {shape}); expected {EXPECTED_IMAGE}")
    if image.size == 0 or image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] not in (1, 3, 4)):
        raise InputError(f"{name}: got shape {shape}; expected {EXPECTED_IMAGE}")
    if image.ndim == 2 or image.shape[2] == 1:
        return np.repeat(image.reshape(image.shape[0], image.shape[1], 1), 3, axis=2)
    return np.ascontiguousarray(image[..., :3])


def resize(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """H x W x 3 uint8 -> size = (height, width); area averaging when shrinking, bilinear when enlarging."""
    height, width = size
    if image.shape[:2] == (height, width):
        return image
    shrink = height * width < image.shape[0] * image.shape[1]
    return cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
