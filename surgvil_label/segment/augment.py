"""Training augmentation (numpy/OpenCV): geometry applied to image and labels alike, photometry to the image.

Synthetic frames are cleaner and more uniform than endoscope video; the jitter, blur and
noise widen what the network accepts, and the random scale covers tools nearer or
farther than the generator puts them.
"""

from __future__ import annotations

import cv2
import numpy as np

from surgvil_label.segment.model import STRIDE


def pad_to_stride(image: np.ndarray, stride: int = STRIDE) -> np.ndarray:
    """Mirrors the bottom and right edges out to a multiple of `stride` (as inference pads)."""
    h, w = image.shape[:2]
    return cv2.copyMakeBorder(image, 0, -h % stride, 0, -w % stride, cv2.BORDER_REFLECT_101)


def augment(image: np.ndarray, labels: np.ndarray, rng: np.random.Generator,
            size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """A random view (height, width) = `size` of an RGB uint8 image (H, W, 3) and its labels (H, W)."""
    image, labels = scale_crop(image, labels, rng, size)
    image, labels = flip(image, labels, rng)
    image = colour_jitter(image, rng)
    if rng.random() < 0.3:
        image = cv2.GaussianBlur(image, (0, 0), rng.uniform(0.3, 1.5))
    if rng.random() < 0.5:
        image = add_noise(image, rng, rng.uniform(1.0, 8.0))
    return image, labels


def scale_crop(image, labels, rng, size: tuple[int, int], scale: tuple[float, float] = (0.7, 1.5)):
    """Rescales by a log-uniform factor, mirrors out what falls short of `size`, crops `size`."""
    s = float(np.exp(rng.uniform(*np.log(scale))))
    h, w = image.shape[:2]
    new = (max(1, round(w * s)), max(1, round(h * s)))
    image = cv2.resize(image, new, interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    labels = cv2.resize(labels, new, interpolation=cv2.INTER_NEAREST)
    out_h, out_w = size
    pad_h, pad_w = max(0, out_h - new[1]), max(0, out_w - new[0])
    if pad_h or pad_w:
        top, left = int(rng.integers(0, pad_h + 1)), int(rng.integers(0, pad_w + 1))
        border = (top, pad_h - top, left, pad_w - left, cv2.BORDER_REFLECT_101)
        image, labels = cv2.copyMakeBorder(image, *border), cv2.copyMakeBorder(labels, *border)
    y = int(rng.integers(0, image.shape[0] - out_h + 1))
    x = int(rng.integers(0, image.shape[1] - out_w + 1))
    return image[y:y + out_h, x:x + out_w], labels[y:y + out_h, x:x + out_w]


def flip(image, labels, rng):
    """Horizontal and vertical flips, each with probability 1/2."""
    if rng.random() < 0.5:
        image, labels = image[:, ::-1], labels[:, ::-1]
    if rng.random() < 0.5:
        image, labels = image[::-1], labels[::-1]
    return np.ascontiguousarray(image), np.ascontiguousarray(labels)


def colour_jitter(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Brightness, contrast, saturation, hue and gamma, each drawn independently."""
    hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV_FULL).astype(np.float32)
    hsv[..., 0] = (hsv[..., 0] + rng.uniform(-8, 8)) % 256
    hsv[..., 1] *= rng.uniform(0.7, 1.3)
    x = cv2.cvtColor(np.clip(hsv, 0, 255).astype(np.uint8), cv2.COLOR_HSV2RGB_FULL).astype(np.float32) / 255.0
    x = x ** rng.uniform(0.8, 1.25)
    mean = x.mean()
    x = (x - mean) * rng.uniform(0.7, 1.3) + mean * rng.uniform(0.7, 1.3)
    return (np.clip(x, 0, 1) * 255 + 0.5).astype(np.uint8)


def add_noise(image: np.ndarray, rng: np.random.Generator, sigma: float) -> np.ndarray:
    """Gaussian noise of `sigma` grey levels."""
    noisy = image.astype(np.float32) + rng.normal(0.0, sigma, image.shape).astype(np.float32)
    return np.clip(noisy + 0.5, 0, 255).astype(np.uint8)
