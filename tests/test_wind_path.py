"""Wind path geometry (paper section 4.1, eq. 6): interpolation, arc length, kernel tables, eq. 6."""
import numpy as np
import pytest

from clsway.path import PathError, WindPath, collision_space


def test_interpolates_its_control_points():
    pts = np.array([[0, 1, 0], [5, 2, 3], [9, 1, 8], [15, 3, 9]], float)
    path = WindPath(pts)
    s = path.closest(pts)
    np.testing.assert_allclose(path.position(s), pts, atol=1e-9)
    assert np.all(np.diff(s) > 0)


def test_arc_length_of_a_circle():
    theta = np.linspace(0, np.pi, 9)
    pts = np.stack([10 * np.cos(theta), np.zeros(9), 10 * np.sin(theta)], 1)
    path = WindPath(pts)
    assert path.length == pytest.approx(np.pi * 10, rel=0.005)
    # Between the inner control points the curve stays on the circle to 0.1%; the end segments,
    # whose outer neighbours are reflected phantom points, to 1.5%.
    s = path.closest(pts)
    inner = path.position(np.linspace(s[1], s[-2], 50))
    assert np.abs(np.linalg.norm(inner[:, [0, 2]], axis=1) - 10).max() < 0.01
    whole = path.position(np.linspace(0, path.length, 100))
    assert np.abs(np.linalg.norm(whole[:, [0, 2]], axis=1) - 10).max() < 0.15


def test_centripetal_has_no_loop_where_uniform_would():
    # Two close points between far ones: uniform Catmull-Rom overshoots into a loop here.
    pts = np.array([[0, 0, 0], [10, 0, 0], [10.2, 0, 0.2], [20, 0, 0]], float)
    path = WindPath(pts)
    x = path.position(np.linspace(0, path.length, 2000))[:, 0]
    assert np.all(np.diff(x) > -1e-6)  # it never runs backwards along x
    # ... where the uniform parametrisation (alpha 0) does: the test can tell them apart.
    from clsway.path import catmull_rom_segment
    ext = np.concatenate([[2 * pts[0] - pts[1]], pts, [2 * pts[-1] - pts[-2]]])
    t = np.linspace(0, 1, 400)
    uniform = np.concatenate([catmull_rom_segment(*ext[i:i + 4], t, 0.0)[:, 0] for i in range(3)])
    assert np.diff(uniform).min() < -1e-3


def test_tangents_are_unit_and_follow_the_curve():
    path = WindPath(np.array([[0, 0, 0], [4, 1, 0], [8, 0, 4], [8, 0, 10]], float))
    s = np.linspace(0, path.length, 40)
    t = path.tangent(s)
    np.testing.assert_allclose(np.linalg.norm(t, axis=1), 1, atol=1e-9)
    fd = path.position(np.minimum(s + 1e-3, path.length)) - path.position(np.maximum(s - 1e-3, 0))
    fd /= np.linalg.norm(fd, axis=1, keepdims=True)
    assert np.min(np.sum(t * fd, axis=1)) > 0.99


def test_table_for_the_kernels():
    path = WindPath(np.array([[0, 0, 0], [10, 0, 0], [20, 0, 10]], float))
    pos, tan, spacing = path.table(0.5)
    assert pos.dtype == np.float32 and tan.shape == pos.shape
    assert spacing <= 0.5 and len(pos) == int(np.ceil(path.length / 0.5)) + 1
    np.testing.assert_allclose(pos[0], [0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(pos[-1], [20, 0, 10], atol=1e-5)
    step = np.linalg.norm(np.diff(pos.astype(np.float64), axis=0), axis=1)
    np.testing.assert_allclose(step, spacing, rtol=0.01)


def test_linear_paths_and_straight_lines():
    path = WindPath(np.array([[0, 0, 0], [3, 0, 4]], float))
    assert path.length == pytest.approx(5.0)
    np.testing.assert_allclose(path.tangent([1.0])[0], [0.6, 0, 0.8], atol=1e-9)
    bent = WindPath(np.array([[0, 0, 0], [1, 0, 0], [1, 0, 1]], float), kind="linear")
    assert bent.length == pytest.approx(2.0)


def test_collision_space_is_eq_6():
    path = WindPath(np.array([[0, 1, 0], [20, 3, 10]], float))
    lo, hi = collision_space(path, a=2.0, b=1.0, tallest_box=14.0)
    # x and z both widen by the larger horizontal extent / a (20 / 2); y by b * H_b
    np.testing.assert_allclose(lo, [0 - 10, 1 - 14, 0 - 10])
    np.testing.assert_allclose(hi, [20 + 10, 3 + 14, 10 + 10])
    straight = WindPath(np.array([[0, 5, 0], [30, 5, 0]], float))
    lo, hi = collision_space(straight, a=2.0, b=1.0, tallest_box=14.0)
    assert hi[2] - lo[2] == pytest.approx(30.0)  # not zero depth
    with pytest.raises(PathError, match="a must be > 0"):
        collision_space(path, a=0.0, b=1.0, tallest_box=14.0)


@pytest.mark.parametrize("points, message", [
    ([[0, 0, 0]], "at least 2 points"),
    ([[1, 2, 3], [1, 2, 3], [1, 2, 3]], "zero length"),
    ([[0, 0, 0], [np.nan, 0, 0]], "finite"),
    ([[0, 0], [1, 1]], "3 coordinates"),
])
def test_bad_paths_say_why(points, message):
    with pytest.raises(PathError, match=message):
        WindPath(np.array(points, float))
    with pytest.raises(PathError, match="kind"):
        WindPath(np.array([[0, 0, 0], [1, 0, 0]], float), kind="bezier")
