"""The augmentation draws of both recipes, and the photometric steps (albumentations 2.x) they switch on.

Every decision comes from the sample's own `np.random.Generator`, and each albumentations transform is handed
a generator derived from it right before it runs, so a sample depends on (row, seed) only: never on the worker
that made it, on the epoch, or on what other samples were drawn before (albumentations keeps one RNG per
transform object, copied into every DataLoader worker, which would repeat augmentations across workers).
Geometric steps (flip, rotation) are not applied here: they are folded into the crop warp (`pairs.crop`).
"""

import os
import random
from dataclasses import dataclass

import cv2
import numpy as np

from uoht_data.pairs.config import PairConfig


@dataclass(frozen=True)
class UohtDraw:
    """Which of the paper's search-crop augmentations one sample gets (the template is left as cropped)."""

    grayscale: bool
    hflip: bool
    noise: bool
    blur: bool
    rotate: bool
    angle: float  # degrees, counter-clockwise; 0 unless `rotate`

    def names(self) -> list[str]:
        """Applied augmentations, by name, in the order they act on the crop."""
        order = ("grayscale", "hflip", "noise", "blur", "rotate")
        return [name for name in order if getattr(self, name)]

    @property
    def photometric(self) -> bool:
        """Whether a photometric step (`Photometric.uoht_search`) runs on the crop."""
        return self.grayscale or self.noise or self.blur


@dataclass(frozen=True)
class OstrackDraw:
    """OSTrack's recipe for one pair: joint grayscale and flip, then a flip and a brightness factor per crop."""

    grayscale: bool
    hflip: bool  # joint: both frames mirrored
    template_hflip: bool
    search_hflip: bool
    template_brightness: float
    search_brightness: float

    def names(self) -> list[str]:
        """Applied augmentations by name; brightness jitter is always on (a random factor per crop)."""
        order = ("grayscale", "hflip", "template_hflip", "search_hflip")
        return [name for name in order if getattr(self, name)] + ["brightness"]

    @property
    def template_mirrored(self) -> bool:
        return self.hflip != self.template_hflip

    @property
    def search_mirrored(self) -> bool:
        return self.hflip != self.search_hflip


def draw_uoht(rng: np.random.Generator, config: PairConfig) -> UohtDraw:
    """Decide the five UOHT augmentations independently, each with the paper's probability."""
    u = rng.random(5).tolist()
    rotate = u[4] < config.uoht_rotate
    angle = float(rng.uniform(*config.rotate_degrees)) if rotate else 0.0
    return UohtDraw(grayscale=u[0] < config.uoht_grayscale, hflip=u[1] < config.uoht_hflip,
                    noise=u[2] < config.uoht_noise, blur=u[3] < config.uoht_blur, rotate=rotate, angle=angle)


def draw_ostrack(rng: np.random.Generator, config: PairConfig) -> OstrackDraw:
    """Decide OSTrack's augmentations for a pair (brightness factor U(max(0, 1 - j), 1 + j) per crop)."""
    u = rng.random(4).tolist()
    low, high = max(0.0, 1.0 - config.brightness_jitter), 1.0 + config.brightness_jitter
    template_brightness, search_brightness = rng.uniform(low, high, size=2).tolist()
    return OstrackDraw(grayscale=u[0] < config.ostrack_grayscale, hflip=u[1] < config.ostrack_joint_hflip,
                       template_hflip=u[2] < config.ostrack_crop_hflip, search_hflip=u[3] < config.ostrack_crop_hflip,
                       template_brightness=template_brightness, search_brightness=search_brightness)


class Photometric:
    """The photometric transforms (albumentations 2.0.8, always-on: whether one runs is decided by the draw).

    Built once per dataset copy (importing albumentations takes about a second); `apply` seeds the transform
    from the sample's generator every call. `strict=True` makes albumentations reject unknown arguments.
    Grayscale is `grayscale`, OpenCV called directly: albumentations' ToGray(num_output_channels=3,
    method="weighted_average") is cvtColor RGB2GRAY and a 3-channel merge, draws nothing, and its per-call overhead
    took more than half its ~110 us (tests/test_pairs.py checks the pixels against it).
    """

    def __init__(self, config: PairConfig, strict: bool = False) -> None:
        os.environ.setdefault("NO_ALBUMENTATIONS_UPDATE", "1")  # no network check at import
        import albumentations as A  # noqa: N812 (the library's own convention)

        self.noise = A.GaussNoise(std_range=config.noise_std_range, mean_range=(0.0, 0.0), per_channel=True,
                                  noise_scale_factor=1.0, p=1.0, strict=strict)
        self.blur = A.GaussianBlur(blur_limit=config.blur_kernel_range, sigma_limit=config.blur_sigma_range, p=1.0,
                                   strict=strict)

    @staticmethod
    def apply(transform: object, image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Run one transform on an RGB uint8 image with random state taken from `rng` (not the transform's own)."""
        seed = int(rng.integers(2**63))
        transform.set_random_state(np.random.default_rng(seed), random.Random(seed))
        return transform(image=image)["image"]

    @staticmethod
    def grayscale(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The RGB uint8 image in grey (Y = 0.299 R + 0.587 G + 0.114 B, OpenCV's fixed point) on 3 channels. It
        takes the seed `apply` would from `rng`, so every later draw of the sample is what it was."""
        rng.integers(2**63)
        gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        return cv2.merge([gray, gray, gray])

    def uoht_search(self, image: np.ndarray, draw: UohtDraw, rng: np.random.Generator) -> np.ndarray:
        """The paper's photometric steps on the search crop, in its order: grayscale, noise, blur."""
        if draw.grayscale:
            image = self.grayscale(image, rng)
        if draw.noise:
            image = self.apply(self.noise, image, rng)
        if draw.blur:
            image = self.apply(self.blur, image, rng)
        return image


__all__ = ["OstrackDraw", "Photometric", "UohtDraw", "draw_ostrack", "draw_uoht"]
