import numpy as np
import pytest

from stack.robot.dh import JOINT_LIMITS
from stack.sim_dart.reach import TcpIk, down_rotation


@pytest.fixture(scope="module")
def ik() -> TcpIk:
    return TcpIk()


def test_down_rotation_points_the_tool_axis_down() -> None:
    for yaw in (0.0, 0.7, np.pi / 2):
        rotation = down_rotation(yaw)
        np.testing.assert_allclose(rotation[:, 2], (0.0, 0.0, -1.0), atol=1e-12)
        assert np.arctan2(rotation[1, 0], rotation[0, 0]) == pytest.approx(yaw)
        assert np.linalg.det(rotation) == pytest.approx(1.0)


@pytest.mark.parametrize(
    "target", [(0.35, -0.25, 0.05), (0.6, 0.0, 0.3), (0.75, 0.2, 0.02), (0.5, 0.25, 0.55)]
)
def test_reachable_targets_are_solved_within_the_joint_ranges(ik: TcpIk, target: tuple) -> None:
    rotation = down_rotation(np.pi / 2)
    solution = ik.solve(np.array(target), rotation)
    assert solution.converged
    assert np.all(np.abs(solution.positions) <= JOINT_LIMITS)
    pose = ik.forward(solution.positions)
    np.testing.assert_allclose(pose[:3, 3], target, atol=1e-5)
    np.testing.assert_allclose(pose[:3, :3], rotation, atol=1e-5)


def test_an_unreachable_target_is_reported_not_converged(ik: TcpIk) -> None:
    solution = ik.solve(np.array([1.6, 0.0, 0.0]), down_rotation(0.0))
    assert not solution.converged and solution.error > 0.1
    assert np.all(np.isfinite(solution.positions))
