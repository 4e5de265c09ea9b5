"""The workspace box: membership of single points and of point sets, NaN included."""

import numpy as np
import pytest

from stack.robot.scene import WORKSPACE


def contains_reference(point: np.ndarray, margin: float) -> bool:
    return bool(
        np.all(point >= np.subtract(WORKSPACE.low, margin))
        and np.all(point <= np.add(WORKSPACE.high, margin))
    )


@pytest.mark.parametrize("margin", [0.0, 0.005])
def test_a_point_is_inside_exactly_when_every_coordinate_is_within_the_grown_box(margin: float) -> None:
    rng = np.random.default_rng(0)
    corners = [np.array(WORKSPACE.low), np.array(WORKSPACE.high)]
    points = [*rng.uniform(-0.2, 1.2, (2000, 3)), *corners]
    points += [c + s * margin * np.array([1.0, -1.0, 1.0]) for c in corners for s in (-1.0, 1.0)]
    points += [np.array([np.nan, 0.0, 0.3]), np.array([0.6, np.inf, 0.3])]
    inside = [WORKSPACE.contains(p, margin) for p in points]
    assert inside == [contains_reference(p, margin) for p in points]
    assert WORKSPACE.contains(corners[0], margin) and not WORKSPACE.contains(points[-2], margin)
    assert isinstance(inside[0], bool) and any(inside) and not all(inside)


def test_a_set_of_points_is_inside_when_all_are() -> None:
    grid = WORKSPACE.grid((3, 3, 3))
    assert WORKSPACE.contains(grid)
    assert not WORKSPACE.contains(np.vstack((grid, [[0.0, 0.0, 0.0]])))
