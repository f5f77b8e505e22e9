"""Image ego-motion: known motions of a textured ground are recovered in the stated convention,
bad frames are refused with a reason and the estimator recovers, bad input and settings are
refused by name; on real PSDet strips it agrees with the label-aligned motion."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from labcl_ros.config import ConfigError
from labcl_ros.harness.image_motion import label_motion, load_drives, motion_error
from labcl_ros.tracking.image_motion import METHODS, ImageMotionConfig, ImageMotionEstimator

SIZE = 600
EGO = (slice(220, 380), slice(250, 350))  # the ego car's black area in the middle of the view
SHARED_PSDET = Path(__file__).resolve().parents[2].parent / "shared" / "psdet"
# Measured by `labcl_bench --image-motion` on this drive: median error 1.7 px, 0.975 of its
# pairs within 5 px; its first 80 pairs, which hold the hardest stretch (the car starts
# moving), gave 1.65 px and 0.925.
REAL_DRIVE = "Rectangular/parking_key_point1116_yq_L"
REAL_MEDIAN_PX = 2.5
REAL_TOLERANCE_PX = 5.0
REAL_SHARE = 0.85


def ground(seed: int = 0, size: int = SIZE) -> np.ndarray:
    """Asphalt-like blotches with a few painted lines."""
    rng = np.random.default_rng(seed)
    texture = cv2.GaussianBlur(rng.uniform(0, 255, (size, size)).astype(np.float32), (0, 0), 2.5)
    texture = cv2.normalize(texture, None, 50, 180, cv2.NORM_MINMAX).astype(np.uint8)
    for x in range(40, size, 130):
        cv2.line(texture, (x, 0), (x + 60, size), 240, 6)
    return cv2.cvtColor(texture, cv2.COLOR_GRAY2BGR)


def with_ego_car(image: np.ndarray) -> np.ndarray:
    """The view with the ego car's black area, which moves with the car, not with the ground."""
    image = image.copy()
    image[EGO] = 0
    return image


def moved(image: np.ndarray, angle: float, shift: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """The ground turned by `angle` about the centre and shifted (prev -> curr pixels), and the
    2 x 3 matrix taking the moved frame's pixels back to `image`'s."""
    centre = ((SIZE - 1) / 2.0, (SIZE - 1) / 2.0)
    forward = cv2.getRotationMatrix2D(centre, np.degrees(angle), 1.0)
    forward[:, 2] += shift
    return cv2.warpAffine(image, forward, (SIZE, SIZE)), cv2.invertAffineTransform(forward)


def grid_points() -> np.ndarray:
    u, v = np.meshgrid(np.linspace(60, 540, 7), np.linspace(60, 540, 7))
    return np.stack([u.ravel(), v.ravel()], axis=1)


def apply(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ matrix[:, :2].T + matrix[:, 2]


def test_the_first_image_gives_none_and_reset_starts_over():
    estimator = ImageMotionEstimator()
    image = with_ego_car(ground())
    assert estimator.update(image) is None
    assert estimator.update(image) is not None
    estimator.reset()
    assert estimator.update(image) is None


@pytest.mark.parametrize("method", ["klt", "ecc", "orb"])
@pytest.mark.parametrize(("angle", "shift"), [(0.0, (0.0, 25.0)), (0.04, (-6.0, 18.0)), (-0.06, (10.0, -12.0))])
def test_a_known_rotation_and_translation_is_recovered(method, angle, shift):
    scene = ground()
    curr, truth = moved(scene, angle, shift)
    estimator = ImageMotionEstimator(ImageMotionConfig(method=method))
    estimator.update(with_ego_car(scene))
    motion = estimator.update(with_ego_car(curr))
    assert motion.ok, motion.reason
    assert motion.matrix.shape == (2, 3) and motion.matrix.dtype == np.float64
    rotation = motion.matrix[:, :2]
    assert np.allclose(rotation @ rotation.T, np.eye(2), atol=1e-9)  # rigid: no scale, no shear
    # cv2 turns the scene counter-clockwise on screen, so the way back turns from u towards v.
    assert motion.rotation == pytest.approx(angle, abs=0.005)
    # Where the estimate puts the moved frame's pixels is where they were in the first frame.
    assert np.abs(apply(motion.matrix, grid_points()) - apply(truth, grid_points())).max() < 1.5
    assert 0.8 < motion.confidence <= 1.0


def test_phase_correlation_recovers_a_translation():
    scene = ground()
    curr, truth = moved(scene, 0.0, (7.0, -20.0))
    estimator = ImageMotionEstimator(ImageMotionConfig(method="phase"))
    estimator.update(with_ego_car(scene))
    motion = estimator.update(with_ego_car(curr))
    assert motion.ok and np.abs(motion.matrix - truth).max() < 1.0


def test_the_matrix_takes_a_current_pixel_to_where_it_was_before():
    # The ground moves 20 px down the image: a mark now at v = 320 was at v = 300 before.
    scene = ground()
    before = scene.copy()
    cv2.circle(before, (200, 300), 6, (255, 255, 255), -1)
    after = np.zeros_like(before)
    after[20:] = before[:-20]
    after[:20] = scene[:20]
    estimator = ImageMotionEstimator()
    estimator.update(before)
    motion = estimator.update(after)
    assert np.allclose(apply(motion.matrix, np.array([[200.0, 320.0]])), [[200.0, 300.0]], atol=0.5)


@pytest.mark.parametrize("method", METHODS)
def test_the_same_frame_twice_is_no_motion(method):
    image = with_ego_car(ground())
    estimator = ImageMotionEstimator(ImageMotionConfig(method=method))
    estimator.update(image)
    motion = estimator.update(image)
    assert motion.ok and np.allclose(motion.matrix, [[1, 0, 0], [0, 1, 0]], atol=0.05)
    assert motion.confidence == pytest.approx(1.0, abs=1e-3)


@pytest.mark.parametrize(("bad", "reason"), [
    (np.zeros((SIZE, SIZE, 3), np.uint8), "too little ground"),
    (np.full((SIZE, SIZE, 3), 128, np.uint8), "uniform frame"),
])
def test_a_black_or_uniform_frame_is_refused_and_the_next_good_pair_recovers(bad, reason):
    scene = ground()
    curr, truth = moved(scene, 0.02, (0.0, 15.0))
    estimator = ImageMotionEstimator()
    estimator.update(with_ego_car(scene))
    refused = estimator.update(bad)
    assert not refused.ok and refused.reason == reason and refused.confidence == 0.0
    after = estimator.update(with_ego_car(scene))
    assert not after.ok and after.reason == f"previous frame: {reason}"
    recovered = estimator.update(with_ego_car(curr))
    assert recovered.ok and np.abs(apply(recovered.matrix, grid_points()) - apply(truth, grid_points())).max() < 1.5


def test_a_black_frame_is_refused_even_when_no_ground_share_is_required():
    estimator = ImageMotionEstimator(ImageMotionConfig(min_ground=0.0))
    estimator.update(np.zeros((SIZE, SIZE, 3), np.uint8))
    assert estimator.update(np.zeros((SIZE, SIZE, 3), np.uint8)).reason == "too little ground"


def test_the_same_frames_always_give_the_same_answer():
    scene = ground()
    curr, _ = moved(scene, 0.03, (4.0, 22.0))
    answers = []
    for _ in range(2):
        estimator = ImageMotionEstimator()
        estimator.update(with_ego_car(scene))
        answers.append(estimator.update(with_ego_car(curr)))
    assert np.array_equal(answers[0].matrix, answers[1].matrix) and answers[0].confidence == answers[1].confidence


def test_a_mostly_black_frame_is_refused_and_a_half_black_one_is_measured():
    scene = ground()
    curr, truth = moved(scene, 0.0, (0.0, 20.0))
    sliver = with_ego_car(curr)
    sliver[:, 12:] = 0  # 2 % of the view left
    estimator = ImageMotionEstimator()
    estimator.update(with_ego_car(scene))
    assert estimator.update(sliver).reason == "too little ground"
    # Half the view black, as a strip beside the car in a black canvas: the black half is masked,
    # so its edge (fixed to the car) does not pull the estimate towards no motion.
    half_prev, half_curr = with_ego_car(scene), with_ego_car(curr)
    half_prev[:, 300:] = 0
    half_curr[:, 300:] = 0
    estimator.reset()
    estimator.update(half_prev)
    motion = estimator.update(half_curr)
    assert motion.ok and np.abs(motion.matrix - truth).max() < 1.0


def test_a_cut_to_another_place_is_refused():
    estimator = ImageMotionEstimator()
    estimator.update(with_ego_car(ground(seed=1)))
    motion = estimator.update(with_ego_car(ground(seed=2)[:, ::-1]))  # other ground, other lines
    assert not motion.ok and motion.reason in ("low confidence", "jump", "no estimate")
    assert np.array_equal(motion.matrix, [[1, 0, 0], [0, 1, 0]])


def test_a_jump_beyond_the_limit_is_refused():
    scene = ground(size=900)
    estimator = ImageMotionEstimator(ImageMotionConfig(method="ecc", max_translation=0.05))
    estimator.update(scene[:SIZE, :SIZE])
    motion = estimator.update(scene[60:SIZE + 60, :SIZE])  # 60 px, over 0.05 x 600
    assert motion.reason == "jump"


def test_a_size_change_is_refused_and_the_new_size_then_measured():
    scene = ground(size=900)
    estimator = ImageMotionEstimator()
    estimator.update(scene[:SIZE, :SIZE])
    assert estimator.update(scene[:400, :400]).reason == "size changed"
    motion = estimator.update(scene[10:410, :400])
    assert motion.ok and motion.matrix[1, 2] == pytest.approx(10.0, abs=0.5)


def test_grey_and_single_channel_images_are_accepted():
    scene = cv2.cvtColor(ground(), cv2.COLOR_BGR2GRAY)
    estimator = ImageMotionEstimator()
    estimator.update(scene)
    assert estimator.update(scene[:, :, None]).ok


def test_a_tiny_image_is_refused_not_raised():
    estimator = ImageMotionEstimator()
    estimator.update(np.zeros((8, 8, 3), np.uint8))
    assert estimator.update(np.zeros((8, 8, 3), np.uint8)).reason == "image too small"


@pytest.mark.parametrize("bad", [
    np.zeros((SIZE, SIZE, 3), np.float32),
    np.zeros((SIZE, SIZE, 4), np.uint8),
    np.zeros((2, SIZE, SIZE, 3), np.uint8),
    [[0, 0], [0, 0]],
])
def test_bad_input_raises_value_error(bad):
    with pytest.raises(ValueError, match="image must be"):
        ImageMotionEstimator().update(bad)


@pytest.mark.parametrize(("field", "value"), [
    ("method", "sift"), ("downscale", 0), ("downscale", 2.5), ("min_confidence", 1.5),
    ("max_translation", -0.1), ("max_rotation", 4.0), ("black_level", 300), ("min_ground", float("nan")),
    ("min_texture", -1.0), ("ego_box", (0.4, 0.4, 0.6)), ("ego_box", (0.6, 0.4, 0.4, 0.6)),
    ("ego_box", (0.4, 0.4, 1.5, 0.6)),
])
def test_bad_settings_are_refused_by_name(field, value):
    with pytest.raises(ConfigError, match=field.split(".")[0]):
        ImageMotionEstimator(ImageMotionConfig(**{field: value}))


def test_the_ego_box_masks_a_car_drawn_in_colour():
    scene = ground()
    curr, truth = moved(scene, 0.0, (0.0, 20.0))
    prev, curr = scene.copy(), curr.copy()
    for image in (prev, curr):  # a bright ego car, fixed to the view: unmasked it would pull to no motion
        image[150:450, 200:400] = (40, 200, 240)
    box = (190 / SIZE, 140 / SIZE, 410 / SIZE, 460 / SIZE)
    estimator = ImageMotionEstimator(ImageMotionConfig(ego_box=box))
    estimator.update(prev)
    motion = estimator.update(curr)
    assert motion.ok and np.abs(motion.matrix - truth).max() < 1.0


def test_real_consecutive_strips_agree_with_the_labels():
    if not SHARED_PSDET.is_dir():
        pytest.skip(f"the shared PSDet copy is not at {SHARED_PSDET}")
    (drive,), _ = load_drives(SHARED_PSDET, [REAL_DRIVE], max_pairs=80)
    estimator = ImageMotionEstimator()
    estimator.update(drive.strips[0])
    errors = []
    for k in range(1, len(drive.strips)):
        motion = estimator.update(drive.strips[k])
        assert motion.ok, motion.reason
        # The labels fix the motion up to a slot spacing; the estimate picks which (as the
        # benchmark's consensus does) and must then agree with the labels' fit.
        said = apply(motion.matrix, drive.points[k].mean(axis=0, keepdims=True))[0]
        reference = label_motion(drive.points[k - 1], drive.points[k], said)
        assert reference.kind in ("continuous", "unlabelled")
        if reference.kind == "continuous":
            errors.append(motion_error(motion.matrix, reference))
    errors = np.array(errors)
    assert len(errors) >= 70
    assert np.median(errors) <= REAL_MEDIAN_PX and (errors <= REAL_TOLERANCE_PX).mean() >= REAL_SHARE
