import numpy as np
import pytest

from roam_mav.metrics import PathDistance, time_to_converge


def test_distance_to_a_line_is_exact_between_sparse_vertices():
    verts = np.array([[0.0, 0, 0], [10.0, 0, 0]])
    d = PathDistance(verts)(np.array([[5.0, 3.0, 4.0], [-3.0, 4.0, 0.0], [12.0, 0.0, 0.0]]))
    np.testing.assert_allclose(d, [5.0, 5.0, 2.0])


def test_distance_to_a_circle_is_nearest_anywhere_not_time_indexed():
    th = np.linspace(0, 2 * np.pi, 2000)
    verts = np.stack([np.cos(th), np.sin(th), 0 * th], axis=1)
    pts = np.array([[0.0, 2.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(PathDistance(verts)(pts), [1.0, 0.5, np.sqrt(2)], atol=1e-5)


def test_time_to_converge():
    t = np.arange(10.0)
    err = np.array([1, 1, 0.05, 0.2, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05])
    assert time_to_converge(t, err, 0.1) == 4.0
    assert time_to_converge(t, np.ones(10), 0.1) is None
    assert time_to_converge(t, np.zeros(10), 0.1) == 0.0


def test_bad_vertices_rejected():
    with pytest.raises(ValueError):
        PathDistance(np.zeros((3, 2)))
