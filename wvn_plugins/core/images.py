"""Camera images as the stages take them: H x W x 3 uint8 RGB, resized to the configured size.

Grey (H x W or H x W x 1) becomes RGB by repeating the channel; RGBA (H x W x 4) drops
the alpha channel. Anything else is an `InputError`. Resizing uses area averaging when
shrinking and bilinear interpolation when enlarging. `centre_box` is the part of an image
that resizing its shortest side and centre-cropping keeps (the authors' release).
"""

from __future__ import annotations

from typing import NamedTuple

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


class Box(NamedTuple):
    """A rectangle of image pixels: rows top..top+height-1, columns left..left+width-1."""

    top: int
    left: int
    height: int
    width: int

    def of(self, image: np.ndarray) -> np.ndarray:
        return image[self.top:self.top + self.height, self.left:self.left + self.width]

    @property
    def shape(self) -> tuple[int, int]:
        return self.height, self.width


def whole(shape: tuple[int, int]) -> Box:
    return Box(0, 0, int(shape[0]), int(shape[1]))


def centre_box(shape: tuple[int, int], size: tuple[int, int]) -> Box:
    """The largest centred box of an image of `shape` (height, width) with the aspect ratio of `size`.

    Resizing it to `size` is what the release does by resizing the shortest side to the
    target and centre-cropping (up to a pixel of rounding); the rest of the image is never seen.
    """
    H, W = int(shape[0]), int(shape[1])
    h, w = size
    if W * h > H * w:  # wider than the target: keep the middle columns
        height, width = H, max(1, min(W, round(H * w / h)))
    else:
        height, width = max(1, min(H, round(W * h / w))), W
    return Box(int((H - height) / 2 + 0.5), int((W - width) / 2 + 0.5), height, width)
