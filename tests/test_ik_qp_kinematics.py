"""Kinematics: the reduced Pinocchio model of the arm, the TCP pose and Jacobian, input checks."""

import numpy as np
import pinocchio as pin
import pytest

from stack.ik_qp import InvalidInput, Kinematics, KinematicsError
from stack.robot.dh import JOINT_LIMITS, JOINT_NAMES, dh_forward_kinematics
from stack.robot.scene import BASE_POSITION
from stack.robot.urdf import ARM_URDF, JOINT_VELOCITY_LIMITS, TCP_OFFSET


@pytest.fixture(scope="module")
def kinematics() -> Kinematics:
    return Kinematics()


def test_model_has_the_six_arm_joints_and_dh_limits(kinematics: Kinematics) -> None:
    assert kinematics.nq == 6
    assert kinematics.joint_names == JOINT_NAMES
    np.testing.assert_allclose(kinematics.upper, JOINT_LIMITS, atol=1e-12)
    np.testing.assert_allclose(kinematics.lower, -JOINT_LIMITS, atol=1e-12)
    np.testing.assert_allclose(kinematics.velocity, JOINT_VELOCITY_LIMITS)


def test_tcp_pose_matches_dh_table_and_full_model(kinematics: Kinematics) -> None:
    full = pin.buildModelFromUrdf(str(ARM_URDF))
    data = full.createData()
    tcp = full.getFrameId("tcp")
    rng = np.random.default_rng(0)
    for q in rng.uniform(-JOINT_LIMITS, JOINT_LIMITS, size=(200, 6)):
        kinematics.update(q)
        flange = dh_forward_kinematics(q)
        expected = np.add(BASE_POSITION, flange[:3, 3] + TCP_OFFSET * flange[:3, 2])
        np.testing.assert_allclose(kinematics.position, expected, atol=1e-9)
        np.testing.assert_allclose(kinematics.rotation, flange[:3, :3], atol=1e-9)
        # Fingers open or closed do not move the TCP: locking them loses nothing.
        q_full = np.r_[q, 0.03, 0.03]
        pin.framesForwardKinematics(full, data, q_full)
        np.testing.assert_allclose(data.oMf[tcp].translation, kinematics.position, atol=1e-12)


def test_jacobian_matches_finite_differences(kinematics: Kinematics) -> None:
    rng = np.random.default_rng(1)
    step = 1e-6
    for q in rng.uniform(-0.9 * JOINT_LIMITS, 0.9 * JOINT_LIMITS, size=(30, 6)):
        kinematics.update(q)
        jacobian = kinematics.jacobian.copy()
        position, rotation = kinematics.position.copy(), kinematics.rotation.copy()
        for j in range(6):
            moved = q.copy()
            moved[j] += step
            kinematics.update(moved)
            linear = (kinematics.position - position) / step
            angular = pin.log3(kinematics.rotation @ rotation.T) / step
            np.testing.assert_allclose(jacobian[:3, j], linear, atol=1e-5)
            np.testing.assert_allclose(jacobian[3:, j], angular, atol=1e-5)


def test_q_is_a_read_only_copy(kinematics: Kinematics) -> None:
    q = np.full(6, 0.1)
    kinematics.update(q)
    q[0] = 1.0
    assert kinematics.q[0] == 0.1
    with pytest.raises(ValueError):
        kinematics.q[0] = 2.0


@pytest.mark.parametrize(
    ("q", "message"),
    [
        (np.zeros(5), r"q must have shape \(6,\), got shape \(5,\)"),
        (np.zeros((6, 1)), r"shape \(6, 1\)"),
        ([0, 0, np.nan, 0, 0, 0], r"q holds non-finite values at \[2\]"),
        ([0, 0, 0, 0, 0, np.inf], r"non-finite values at \[5\]"),
        (["a"] * 6, "q must be 6 numbers"),
    ],
)
def test_bad_joint_state_is_refused_by_name(kinematics: Kinematics, q, message: str) -> None:
    with pytest.raises(InvalidInput, match=message):
        kinematics.update(q)


def test_reading_before_update_says_what_to_do() -> None:
    with pytest.raises(KinematicsError, match=r"update\(q\) must be called"):
        _ = Kinematics().position


def test_unknown_frame_and_joint_are_named() -> None:
    with pytest.raises(KinematicsError, match="no frame 'gripper_tip'"):
        Kinematics(frame="gripper_tip")
    with pytest.raises(KinematicsError, match="no joints"):
        Kinematics(arm_joints=(*JOINT_NAMES[:5], "joint_7"))


def test_pose_arrays_are_read_only_and_survive_the_next_update(kinematics: Kinematics) -> None:
    kinematics.update(np.zeros(6))
    position, jacobian = kinematics.position, kinematics.jacobian
    for array in (position, kinematics.rotation, jacobian):
        assert not array.flags.writeable
    kept = position.copy()
    kinematics.update(np.full(6, 0.3))
    np.testing.assert_array_equal(position, kept)
    assert not np.allclose(kinematics.position, kept)
