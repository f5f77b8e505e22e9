"""The photometric augmentation as the trainer ran it before the fast path: colour jitter as seven
float32 passes over the view (brightness, grey, contrast, grey again, saturation, clip, truncation
to uint8), then the same blur and erasing (`blur_and_erase`).

It draws the same random numbers in the same order, so the two differ only by rounding (within
one grey level, which the tests hold), and it is the cost of today's step in `labcl_bench --train`.
"""

from __future__ import annotations

import numpy as np

from labcl_ros.training.augment import LUMA, blur_and_erase
from labcl_ros.training.config import AugmentConfig


def photometric_reference(image: np.ndarray, rng: np.random.Generator, config: AugmentConfig) -> np.ndarray:
    x = image.astype(np.float32)
    x *= rng.uniform(1 - config.brightness, 1 + config.brightness)
    gray = x @ LUMA
    x = (x - gray.mean()) * rng.uniform(1 - config.contrast, 1 + config.contrast) + gray.mean()
    gray = (x @ LUMA)[..., None]
    x = gray + (x - gray) * rng.uniform(1 - config.saturation, 1 + config.saturation)
    out = np.clip(x, 0, 255).astype(np.uint8)
    return blur_and_erase(out, rng, config)
