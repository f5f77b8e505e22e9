import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from labcl_ros.tracking import se2

poses = st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(-3.1, 3.1)).map(np.array)


@given(poses, poses)
def test_between_undoes_compose(a, b):
    assert np.allclose(se2.between(a, se2.compose(a, b)), b, atol=1e-9)


@given(poses)
def test_inverse_composes_to_identity(a):
    assert np.allclose(se2.compose(a, se2.inverse(a)), se2.IDENTITY, atol=1e-9)


@given(poses, poses)
def test_apply_agrees_with_compose(a, b):
    point = np.array([[1.5, -0.5]])
    assert np.allclose(se2.apply(a, se2.apply(b, point)), se2.apply(se2.compose(a, b), point), atol=1e-9)


def test_interpolate_takes_the_short_way_round():
    a, b = np.array([0.0, 0.0, 3.0]), np.array([2.0, 4.0, -3.0])
    half = se2.interpolate(a, b, 0.5)
    assert np.allclose(half[:2], [1.0, 2.0])
    assert abs(abs(half[2]) - np.pi) < 0.15  # through pi, not through 0

