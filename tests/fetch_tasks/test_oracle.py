"""The oracle's errors: exact sizes, the directions they point in, and stable streams."""

from __future__ import annotations

import numpy as np
import pytest

from fetch_tasks.episode import EstimatorConfig
from fetch_tasks.oracle import DIRECTIONS, OracleNoise, perturb

CENTRE = np.array([1.3, 0.1, 0.05])
AXIS = np.array([0.6, 0.8, 0.1])  # tilted a little out of the horizontal


def _angle_deg(a, b):
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    return np.degrees(np.arccos(np.clip(np.dot(a, b), -1.0, 1.0)))


@pytest.mark.parametrize(("direction", "sign"), [("up", 1.0), ("down", -1.0)])
@pytest.mark.parametrize("seed", range(5))
def test_up_and_down_move_only_the_height_by_exactly_the_error(direction, sign, seed):
    c, a = perturb(CENTRE, AXIS, OracleNoise(15.0, 0.0, direction), np.random.default_rng(seed))
    assert c[:2].tolist() == CENTRE[:2].tolist()  # x and y untouched, bit for bit
    assert c[2] - CENTRE[2] == pytest.approx(sign * 0.015, abs=1e-12)
    np.testing.assert_allclose(a, AXIS / np.linalg.norm(AXIS), atol=1e-12)


@pytest.mark.parametrize("direction", ["up", "down"])
def test_a_vertical_directions_axis_error_is_exact_and_leaves_the_centre_alone(direction):
    noise = OracleNoise(10.0, 20.0, direction)
    c, a = perturb(CENTRE, AXIS, noise, np.random.default_rng(3))
    assert _angle_deg(a, AXIS) == pytest.approx(20.0, abs=1e-9)
    assert c[:2].tolist() == CENTRE[:2].tolist()
    assert np.linalg.norm(c - CENTRE) == pytest.approx(0.010, abs=1e-12)
    # the same yaw as 'across' and 'along' turn, on the same draw
    _, a_across = perturb(CENTRE, AXIS, OracleNoise(10.0, 20.0, "across"),
                          np.random.default_rng(3))
    np.testing.assert_allclose(a, a_across, rtol=0, atol=1e-15)


@pytest.mark.parametrize("direction", ["random", "across", "along"])
def test_horizontal_directions_leave_the_height_alone(direction):
    c, _ = perturb(CENTRE, AXIS, OracleNoise(25.0, 0.0, direction), np.random.default_rng(1))
    assert c[2] == CENTRE[2]
    assert np.linalg.norm(c - CENTRE) == pytest.approx(0.025, abs=1e-12)


# The outputs (and the next draw) of the older directions before 'up' and 'down' came:
# published tolerance maps and oracle runs depend on these streams staying the same.
_BEFORE_VERTICAL = {
    "random": ([1.3095832439862132, 0.09277771264067196, 0.05],
               [0.7304014327264915, 0.673770610512249, -0.11201299692910667],
               0.8735534453962619),
    "across": ([1.3096, 0.09280000000000001, 0.05],
               [0.7944045668433715, 0.5998104960961635, 0.09564911369829536],
               0.8972138009695755),
    "along": ([1.2928, 0.09040000000000001, 0.05],
              [0.7944045668433715, 0.5998104960961635, 0.09564911369829536],
              0.8972138009695755),
}


@pytest.mark.parametrize("direction", sorted(_BEFORE_VERTICAL))
def test_older_directions_draw_the_same_stream(direction):
    rng = np.random.default_rng(7)
    c, a = perturb(CENTRE, AXIS, OracleNoise(12.0, 16.0, direction), rng)
    centre, axis, next_draw = _BEFORE_VERTICAL[direction]
    np.testing.assert_allclose(c, centre, rtol=0, atol=1e-15)
    np.testing.assert_allclose(a, axis, rtol=0, atol=1e-15)
    assert rng.random() == next_draw


@pytest.mark.parametrize("direction", ["sideways", "z", "UP", ""])
def test_an_unknown_direction_is_refused_naming_the_allowed_ones(direction):
    with pytest.raises(ValueError, match="allowed: random, across, along, up, down"):
        OracleNoise(5.0, 0.0, direction)
    with pytest.raises(ValueError, match="allowed: "):
        EstimatorConfig("oracle", 5.0, 0.0, direction)


def test_every_direction_is_accepted_and_labelled():
    for d in DIRECTIONS:
        assert EstimatorConfig("oracle", 5.0, 0.0, d).label() == f"oracle+5mm/0deg({d})"
