"""The stress runs' frames: every malformed kind comes in turn and is refused by the shared decoder."""

from __future__ import annotations

import numpy as np
import pytest

from labcl_ros.harness.frames import BOMB_SIDE, COMPRESSED_KINDS, RAW_KINDS, bad_cases, scene_image
from labcl_ros.imaging import decode_compressed, decode_raw, encode_compressed


@pytest.mark.parametrize(("compressed", "kinds"), [(False, RAW_KINDS), (True, COMPRESSED_KINDS)])
def test_bad_cases_cycle_through_every_kind_and_are_all_refused(compressed: bool, kinds: tuple[str, ...]) -> None:
    cases = bad_cases(2 * len(kinds) + 1, compressed, seed=3)
    assert [case.kind for case in cases] == [kinds[i % len(kinds)] for i in range(len(cases))]
    assert all(case.refused_locally() for case in cases)
    again = bad_cases(len(cases), compressed, seed=3)
    assert [case.fields for case in again] == [case.fields for case in cases]  # a seed gives the same cases


def test_the_bomb_declares_a_huge_image_in_a_small_file() -> None:
    (bomb,) = [case for case in bad_cases(len(COMPRESSED_KINDS), True) if case.kind == "bomb_header"]
    data = bomb.fields["data"]
    sof = data.find(b"\xff\xc0")
    assert int.from_bytes(data[sof + 5:sof + 7], "big") == BOMB_SIDE == int.from_bytes(data[sof + 7:sof + 9], "big")
    assert len(data) < 10_000


def test_the_scene_decodes_both_ways() -> None:
    image = scene_image(64, seed=1)
    assert image.shape == (64, 64, 3) and image.max() == 235  # the painted lines
    np.testing.assert_array_equal(decode_compressed(encode_compressed(image, "png"), "png"), image)
    raw = decode_raw("bgr8", 64, 64, 64 * 3, image.tobytes(), False)
    np.testing.assert_array_equal(raw, image)
