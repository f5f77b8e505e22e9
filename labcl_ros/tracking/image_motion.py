"""Ego-motion between consecutive around-view images, from the images alone.

A bird's-eye view shows the ground, and the ground is rigid, so the car's motion between two
frames is one rotation and translation of the image plane (no scale: the view's metres per pixel
are fixed). `ImageMotionEstimator.update` returns it for each new frame as a 2 x 3 matrix taking
the current frame's pixels to the previous frame's, with a confidence and, when it must not be
used, the reason.

Masked out before matching: near-black pixels of either frame (the mosaic's borders and the
ego-car area, wherever they lie: at a PSDet strip's edge or in the middle of a 600 x 600 view) and
an optional fixed box. Matching runs on a downscaled grey copy cropped to the pixels valid in
either frame, so a strip inside a black canvas costs what the strip costs.

Methods (`ImageMotionConfig.method`), compared on the PSDet validation drives by `labcl_bench
--image-motion` (docs/tracking_image_motion.md has the table):
- "klt" (the default, the most accurate there and among the fastest): corners of this frame
  tracked into the previous one (pyramidal Lucas-Kanade, started from the previous pair's
  motion), then a RANSAC rotation + translation fit;
- "ecc": OpenCV's ECC (cv2.findTransformECC, MOTION_EUCLIDEAN), masked, started from the best
  of three guesses (the previous pair's motion, phase correlation, no motion) on a half-size
  copy, then refined at the working size;
- "orb": ORB features matched across the frames, then the same RANSAC fit;
- "phase": phase correlation (cv2.phaseCorrelate), translation only.

Every method's estimate is scored the same way: the zero-mean normalised cross-correlation of the
two frames' common ground after aligning them, which is high for the same ground well aligned and
low for a cut to another place or a wrong alignment. No ROS imports.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from labcl_ros.config import ConfigError, check_range

METHODS = ("klt", "ecc", "orb", "phase")
# Smallest working image side in pixels that still carries ground texture to match.
MIN_WORKING_SIDE = 16
# Pixels this close to a masked one are left out too: JPEG ringing and the blur of the downscale
# smear the black edge into the ground.
MASK_MARGIN = 1
# The aligned frames must share this much of the current frame's ground to be judged at all.
MIN_OVERLAP = 0.25
MIN_POINT_MATCHES = 6  # klt and orb: fewer inlier correspondences than this is no estimate
RANSAC_THRESHOLD = 1.5  # working-image pixels
RANSAC_SAMPLES = 100  # two-correspondence samples: with 70 % of the matches wrong, 9 are right on average
KLT_CORNERS = 100
KLT_WINDOW = 15
KLT_LEVELS = 3
KLT_ROUND_TRIP = 1.0  # working-image pixels a corner tracked there and back may miss home by
ECC_ITERATIONS = 40
ECC_EPSILON = 1e-4
ECC_BLUR = 3  # Gaussian kernel ECC smooths images and masks with


@dataclass(frozen=True)
class ImageMotionConfig:
    """How the motion is measured and when an estimate is refused."""

    method: str = "klt"  # one of METHODS
    # Integer factor the grey image is shrunk by before matching (area averaging): 4 turns a
    # 600 x 600 view into 150 x 150, enough for 30 frames/s on one core.
    downscale: int = 4
    # Estimates whose confidence (normalised cross-correlation of the aligned ground) is below
    # this are refused as "low confidence": a cut to another place or a failed alignment.
    min_confidence: float = 0.5
    # Largest motion of the image centre between two frames, as a fraction of the image's larger
    # side; more is refused as a "jump". PSDet's drives move up to about 0.18 of the strip a frame.
    max_translation: float = 0.25
    max_rotation: float = 0.2  # rad between two frames; more is a "jump"
    # Pixels whose grey level is at or below this, in either frame, are no ground (black mosaic
    # borders, the ego car's black area).
    black_level: int = 20
    # A fixed box (x0, y0, x1, y1) as fractions of the image width and height that is never
    # ground, e.g. an ego car drawn in colour; None for none.
    ego_box: tuple[float, float, float, float] | None = None
    # A frame whose unmasked share is below this is refused as "too little ground".
    min_ground: float = 0.05
    # A frame whose ground varies less than this (grey-level standard deviation) is a "uniform frame".
    min_texture: float = 2.0

    def validate(self) -> ImageMotionConfig:
        if self.method not in METHODS:
            raise ConfigError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if not isinstance(self.downscale, int) or isinstance(self.downscale, bool) or not 1 <= self.downscale <= 16:
            raise ConfigError(f"downscale must be an integer in [1, 16], got {self.downscale!r}")
        check_range("min_confidence", self.min_confidence, 0.0, 1.0)
        check_range("max_translation", self.max_translation, 0.0, 1.0)
        check_range("max_rotation", self.max_rotation, 0.0, math.pi)
        check_range("black_level", self.black_level, 0, 254)
        check_range("min_ground", self.min_ground, 0.0, 1.0)
        check_range("min_texture", self.min_texture, 0.0, 255.0)
        if self.ego_box is not None:
            box = tuple(self.ego_box)
            if len(box) != 4:
                raise ConfigError(f"ego_box must be (x0, y0, x1, y1), got {self.ego_box!r}")
            for name, value in zip(("ego_box.x0", "ego_box.y0", "ego_box.x1", "ego_box.y1"), box, strict=True):
                check_range(name, value, 0.0, 1.0)
            if box[0] >= box[2] or box[1] >= box[3]:
                raise ConfigError(f"ego_box must have x0 < x1 and y0 < y1, got {self.ego_box!r}")
        return self


@dataclass(frozen=True)
class ImageMotion:
    """The motion from the previous frame to this one.

    `matrix` (2 x 3, rigid): [u_prev, v_prev] = matrix @ [u_curr, v_curr, 1] in pixels of the
    full-size input, i.e. where a ground point seen now at (u, v) was seen in the previous frame.
    When `reason` is not empty the estimate must not be used (the matrix is then the identity).
    """

    matrix: np.ndarray
    confidence: float
    reason: str = ""

    @property
    def ok(self) -> bool:
        return not self.reason

    @property
    def rotation(self) -> float:
        """Rotation angle in rad, turning u towards v (clockwise on screen, where v points down)."""
        return math.atan2(self.matrix[1, 0], self.matrix[0, 0])


@dataclass
class _Frame:
    """One input image as the methods need it: its grey copy at the working size and which of
    its pixels are ground."""

    shape: tuple[int, ...]
    grey: np.ndarray  # float32, working size
    valid: np.ndarray  # bool, working size
    problem: str  # "" or why this frame cannot be matched


def _identity() -> np.ndarray:
    return np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def _refused(reason: str, confidence: float = 0.0) -> ImageMotion:
    return ImageMotion(_identity(), float(confidence), reason)


class ImageMotionEstimator:
    """Rigid ground-plane motion between consecutive frames; keeps the previous frame."""

    def __init__(self, config: ImageMotionConfig | None = None) -> None:
        self.config = (config or ImageMotionConfig()).validate()
        self._previous: _Frame | None = None
        # Working-size 2 x 3 of the last good pair. A refused pair keeps it as the next guess: the
        # car moves on smoothly past a frame that could not be matched, and at 70 to 110 px a frame
        # KLT finds the ground again only from a guess.
        self._last_motion: np.ndarray | None = None

    def reset(self) -> None:
        self._previous = None
        self._last_motion = None

    def update(self, image_bgr: np.ndarray) -> ImageMotion | None:
        """The motion from the previous image to `image_bgr` (BGR or grey uint8); None for the
        first image after construction or `reset`. Raises ValueError for anything but an
        (H, W), (H, W, 1) or (H, W, 3) uint8 array; every such image gets an answer."""
        frame = self._prepare(image_bgr)
        previous, self._previous = self._previous, frame
        if previous is None:
            return None
        return self._pair(previous, frame)

    def _pair(self, previous: _Frame, current: _Frame) -> ImageMotion:
        if current.shape[:2] != previous.shape[:2]:
            return _refused("size changed")
        if current.problem:
            return _refused(current.problem)
        if previous.problem:
            return _refused(f"previous frame: {previous.problem}")
        box = _crop_box(previous.valid | current.valid)
        prev, curr = _Crop.of(previous, box), _Crop.of(current, box)
        warp = _METHOD_FUNCTIONS[self.config.method](prev, curr, self._guess(box))
        if warp is None or not np.isfinite(warp).all():
            return _refused("no estimate")
        warp = _rigid(warp)
        confidence = _alignment_score(prev, curr, warp)
        motion = ImageMotion(self._full_size(warp, box), confidence)
        height, width = current.shape[:2]
        centre = np.array([(width - 1) / 2.0, (height - 1) / 2.0, 1.0])
        shift = float(np.hypot(*(motion.matrix @ centre - centre[:2])))
        if shift > self.config.max_translation * max(height, width) or abs(motion.rotation) > self.config.max_rotation:
            return _refused("jump", confidence)
        if confidence < self.config.min_confidence:
            return _refused("low confidence", confidence)
        self._last_motion = _crop_to_frame(warp, box)
        return motion

    def _guess(self, box: tuple[int, int, int, int]) -> np.ndarray | None:
        """The last good pair's motion in this crop's coordinates: the car moves smoothly."""
        if self._last_motion is None:
            return None
        return _frame_to_crop(self._last_motion, box)

    def _full_size(self, warp: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
        """A crop-coordinate warp in full-size pixels: working pixel centres sit at
        (u + 0.5) / f - 0.5 of the full image."""
        f = float(self.config.downscale)
        to_working = np.array([[1 / f, 0.0, 0.5 / f - 0.5], [0.0, 1 / f, 0.5 / f - 0.5], [0.0, 0.0, 1.0]])
        full = np.linalg.inv(to_working) @ _homogeneous(_crop_to_frame(warp, box)) @ to_working
        return full[:2].copy()

    def _prepare(self, image: np.ndarray) -> _Frame:
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
            raise ValueError(f"image must be a uint8 numpy array, got "
                             f"{getattr(image, 'dtype', type(image).__name__)}")
        if image.ndim == 3 and image.shape[2] in (1, 3):
            grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.shape[2] == 3 else image[:, :, 0]
        elif image.ndim == 2:
            grey = image
        else:
            raise ValueError(f"image must be (H, W), (H, W, 1) or (H, W, 3), got shape {image.shape}")
        f = self.config.downscale
        height, width = grey.shape
        small_h, small_w = height // f, width // f
        if min(small_h, small_w) < MIN_WORKING_SIDE:
            empty = np.zeros((max(small_h, 1), max(small_w, 1)), dtype=bool)
            return _Frame(image.shape, empty.astype(np.float32), empty, "image too small")
        grey = grey[:small_h * f, :small_w * f]
        small_grey = cv2.resize(grey, (small_w, small_h), interpolation=cv2.INTER_AREA).astype(np.float32)
        # A working pixel is ground only when every full-size pixel under it is: the darkest
        # pixel of each f x f block (an erosion anchored at the block's corner) is above black.
        darkest = cv2.erode(grey, np.ones((f, f), np.uint8), anchor=(0, 0))[::f, ::f] if f > 1 else grey
        ground = (darkest > self.config.black_level).astype(np.uint8)
        if self.config.ego_box is not None:
            x0, y0, x1, y1 = self.config.ego_box
            ground[int(y0 * small_h):int(math.ceil(y1 * small_h)), int(x0 * small_w):int(math.ceil(x1 * small_w))] = 0
        valid = cv2.erode(ground, np.ones((2 * MASK_MARGIN + 1,) * 2, np.uint8), borderValue=1).astype(bool)
        problem = ""
        if not valid.any() or float(valid.mean()) < self.config.min_ground:
            problem = "too little ground"
        elif float(small_grey[valid].std()) < self.config.min_texture:
            problem = "uniform frame"
        return _Frame(image.shape, small_grey, valid, problem)


@dataclass
class _Crop:
    """A frame cut to the pair's common box, its masked pixels set to its ground's mean so
    that they add no edges."""

    grey: np.ndarray
    valid: np.ndarray

    @classmethod
    def of(cls, frame: _Frame, box: tuple[int, int, int, int]) -> _Crop:
        x0, y0, x1, y1 = box
        valid = frame.valid[y0:y1, x0:x1]
        grey = frame.grey[y0:y1, x0:x1]
        mean = float(grey[valid].mean()) if valid.any() else 0.0
        return cls(np.where(valid, grey, np.float32(mean)), valid)


def _crop_box(valid: np.ndarray) -> tuple[int, int, int, int]:
    rows = np.flatnonzero(valid.any(axis=1))
    cols = np.flatnonzero(valid.any(axis=0))
    return int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1


def _homogeneous(matrix: np.ndarray) -> np.ndarray:
    return np.vstack([matrix, [0.0, 0.0, 1.0]])


def _shift(dx: float, dy: float) -> np.ndarray:
    return np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]])


def _crop_to_frame(warp: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
    """A warp between crop coordinates as one between working-frame coordinates."""
    x0, y0 = box[0], box[1]
    return (_shift(x0, y0) @ _homogeneous(warp) @ _shift(-x0, -y0))[:2]


def _frame_to_crop(warp: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
    x0, y0 = box[0], box[1]
    return (_shift(-x0, -y0) @ _homogeneous(warp) @ _shift(x0, y0))[:2]


def _rigid(warp: np.ndarray) -> np.ndarray:
    """The nearest rotation + translation to a 2 x 3 warp, keeping where the crop's origin goes."""
    angle = math.atan2(warp[1, 0] - warp[0, 1], warp[0, 0] + warp[1, 1])
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, warp[0, 2]], [s, c, warp[1, 2]]], dtype=np.float64)


def _alignment_score(prev: _Crop, curr: _Crop, warp: np.ndarray) -> float:
    """Zero-mean normalised cross-correlation over the ground both frames see once aligned,
    clipped to [0, 1]; 0 when they share too little ground to judge."""
    height, width = curr.grey.shape
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    warped = cv2.warpAffine(prev.grey, warp, (width, height), flags=flags)
    inside = cv2.warpAffine(prev.valid.astype(np.uint8), warp, (width, height), flags=cv2.INTER_NEAREST
                            | cv2.WARP_INVERSE_MAP, borderValue=0).astype(bool) & curr.valid
    if inside.sum() < MIN_OVERLAP * max(curr.valid.sum(), 1):
        return 0.0
    a = warped[inside] - warped[inside].mean()
    b = curr.grey[inside] - curr.grey[inside].mean()
    norm = math.sqrt(float(a @ a) * float(b @ b))
    return float(np.clip(float(a @ b) / norm, 0.0, 1.0)) if norm > 0 else 0.0


def _phase_shift(prev: _Crop, curr: _Crop) -> np.ndarray:
    """Translation-only warp (curr -> prev coordinates) by phase correlation."""
    window = cv2.createHanningWindow(curr.grey.shape[::-1], cv2.CV_32F)
    (dx, dy), _ = cv2.phaseCorrelate(curr.grey, prev.grey, window)
    return np.array([[1.0, 0.0, dx], [0.0, 1.0, dy]])


def _phase(prev: _Crop, curr: _Crop, guess: np.ndarray | None) -> np.ndarray:
    return _phase_shift(prev, curr)


def _ecc_run(prev: np.ndarray, curr: np.ndarray, prev_valid: np.ndarray, curr_valid: np.ndarray,
             start: np.ndarray) -> tuple[float, np.ndarray]:
    """ECC from `start`; (-1, start) when it does not converge. The input mask must cover both
    frames' ground: ECC masks only the input (previous) image, so the current frame's mask is
    carried there through the start warp."""
    height, width = prev.shape
    carried = cv2.warpAffine(curr_valid.astype(np.uint8), start, (width, height),
                             flags=cv2.INTER_NEAREST, borderValue=0)
    mask = (prev_valid & carried.astype(bool)).astype(np.uint8)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, ECC_ITERATIONS, ECC_EPSILON)
    try:
        score, warp = cv2.findTransformECC(curr, prev, start.astype(np.float32), cv2.MOTION_EUCLIDEAN,
                                           criteria, mask, ECC_BLUR)
    except cv2.error:  # no convergence, or the mask left too little
        return -1.0, start
    return float(score), warp.astype(np.float64)


def _ecc(prev: _Crop, curr: _Crop, guess: np.ndarray | None) -> np.ndarray | None:
    # Repetitive slot lines give several plausible alignments; the coarse copy decides among
    # the guesses, then the working size refines the winner.
    half = (max(curr.grey.shape[1] // 2, 1), max(curr.grey.shape[0] // 2, 1))
    small = [cv2.resize(image, half, interpolation=cv2.INTER_AREA) for image in (prev.grey, curr.grey)]
    small_valid = [cv2.resize(mask.astype(np.uint8), half, interpolation=cv2.INTER_NEAREST).astype(bool)
                   for mask in (prev.valid, curr.valid)]
    starts = [_identity(), _phase_shift(prev, curr)] + ([guess] if guess is not None else [])
    best_score, best = -1.0, None
    for start in starts:
        coarse = start.copy()
        coarse[:, 2] /= 2.0
        score, warp = _ecc_run(*small, *small_valid, coarse)
        if score > best_score:
            best_score, best = score, warp
    if best is None:
        return None
    best[:, 2] *= 2.0
    score, warp = _ecc_run(prev.grey, curr.grey, prev.valid, curr.valid, best)
    return warp if score >= 0 else best


def fit_rigid(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The rotation + translation taking (N, 2) `source` onto `target` in the least-squares
    sense (2-D Kabsch), as a 2 x 3 matrix; N >= 2."""
    source, target = np.asarray(source, np.float64), np.asarray(target, np.float64)
    mean_s, mean_t = source.mean(axis=0), target.mean(axis=0)
    a, b = source - mean_s, target - mean_t
    angle = math.atan2(float((a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).sum()), float((a * b).sum()))
    rotation = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    return np.hstack([rotation, (mean_t - rotation @ mean_s)[:, None]])


def _rigid_fit(curr_points: np.ndarray, prev_points: np.ndarray) -> np.ndarray | None:
    """RANSAC rotation + translation taking `curr_points` onto `prev_points`, then a least-squares
    fit on the inliers. OpenCV's estimateAffinePartial2D would fit a scale too; this samples
    rigid motions from two correspondences each, all at once, with a fixed seed so the same
    frames always give the same answer."""
    count = len(curr_points)
    if count < MIN_POINT_MATCHES:
        return None
    curr_points, prev_points = curr_points.astype(np.float64), prev_points.astype(np.float64)
    first, second = np.random.default_rng(0).integers(0, count, size=(2, RANSAC_SAMPLES))
    apart = first != second
    first, second = first[apart], second[apart]
    a, b = curr_points[second] - curr_points[first], prev_points[second] - prev_points[first]
    angle = np.arctan2(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0], (a * b).sum(axis=1))
    cos, sin = np.cos(angle)[:, None], np.sin(angle)[:, None]  # (K, 1): one motion per sample
    (x, y), (x0, y0), (p0, q0) = curr_points.T, curr_points[first].T, prev_points[first].T
    # Each sample's motion turns about its first correspondence and puts it on its partner.
    du = cos * (x - x0[:, None]) - sin * (y - y0[:, None]) + p0[:, None] - prev_points[:, 0]
    dv = sin * (x - x0[:, None]) + cos * (y - y0[:, None]) + q0[:, None] - prev_points[:, 1]
    inliers = du * du + dv * dv <= RANSAC_THRESHOLD**2
    keep = inliers[int(inliers.sum(axis=1).argmax())]
    if keep.sum() < MIN_POINT_MATCHES:
        return None
    return fit_rigid(curr_points[keep], prev_points[keep])


def _klt(prev: _Crop, curr: _Crop, guess: np.ndarray | None) -> np.ndarray | None:
    image_prev, image_curr = (np.clip(c.grey, 0, 255).astype(np.uint8) for c in (prev, curr))
    corners = cv2.goodFeaturesToTrack(image_curr, KLT_CORNERS, 0.01, 3, mask=curr.valid.astype(np.uint8))
    if corners is None:
        return None
    corners = corners.reshape(-1, 2).astype(np.float32)
    start = corners if guess is None else (corners @ guess[:, :2].T + guess[:, 2]).astype(np.float32)
    flow = {"winSize": (KLT_WINDOW, KLT_WINDOW), "maxLevel": KLT_LEVELS}
    tracked, found, _ = cv2.calcOpticalFlowPyrLK(image_curr, image_prev, corners, start.copy(),
                                                 flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **flow)
    # Tracked back, a corner must come home: repetitive paint and parallax make LK settle on
    # a look-alike, and the way back then ends elsewhere.
    back, found_back, _ = cv2.calcOpticalFlowPyrLK(image_prev, image_curr, tracked, corners.copy(),
                                                   flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **flow)
    height, width = prev.valid.shape
    u = np.clip(np.round(tracked[:, 0]).astype(np.int64), 0, width - 1)
    v = np.clip(np.round(tracked[:, 1]).astype(np.int64), 0, height - 1)
    keep = (found.ravel().astype(bool) & found_back.ravel().astype(bool) & prev.valid[v, u]
            & (np.linalg.norm(back - corners, axis=1) <= KLT_ROUND_TRIP))
    return _rigid_fit(corners[keep], tracked[keep])


def _orb(prev: _Crop, curr: _Crop, guess: np.ndarray | None) -> np.ndarray | None:
    # Made per call: OpenCV's feature objects are not safe to share across threads.
    orb = cv2.ORB_create(nfeatures=400, edgeThreshold=8, patchSize=15, fastThreshold=10)
    found = []
    for crop in (prev, curr):
        image = np.clip(crop.grey, 0, 255).astype(np.uint8)
        keypoints, descriptors = orb.detectAndCompute(image, crop.valid.astype(np.uint8))
        if descriptors is None:
            return None
        found.append((keypoints, descriptors))
    (kp_prev, d_prev), (kp_curr, d_curr) = found
    matches = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(d_curr, d_prev)
    curr_points = np.array([kp_curr[m.queryIdx].pt for m in matches], dtype=np.float32).reshape(-1, 2)
    prev_points = np.array([kp_prev[m.trainIdx].pt for m in matches], dtype=np.float32).reshape(-1, 2)
    return _rigid_fit(curr_points, prev_points)


_METHOD_FUNCTIONS = {"ecc": _ecc, "klt": _klt, "orb": _orb, "phase": _phase}
