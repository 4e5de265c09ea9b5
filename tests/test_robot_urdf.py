"""The arm model: generated URDF, D-H forward kinematics, reach, and loader errors."""

import subprocess
import sys
import textwrap

import numpy as np
import pinocchio as pin
import pytest
from scipy.optimize import least_squares

from stack.robot import JOINT_NAMES, RobotModelError, Workspace, dh_forward_kinematics
from stack.robot.dh import JOINT_LIMITS
from stack.robot.urdf import ARM_URDF, SCENE_URDF, arm_urdf, read_urdf, scene_urdf

REACH_GRID = Workspace(low=(0.36, -0.24, 0.075), high=(0.84, 0.24, 0.525)).grid((5, 5, 4))
"""The centres of a 5x5x4 partition of the (open) workspace box."""


@pytest.fixture(scope="module")
def model() -> pin.Model:
    return pin.buildModelFromUrdf(str(ARM_URDF))


def arm_q(model: pin.Model, q6: np.ndarray) -> np.ndarray:
    q = pin.neutral(model)
    q[:6] = q6
    return q


def test_committed_urdf_matches_generator() -> None:
    assert ARM_URDF.read_text() == arm_urdf()
    assert SCENE_URDF.read_text() == scene_urdf()


def test_joint_names_and_limits(model: pin.Model) -> None:
    assert [model.names[i] for i in range(1, 7)] == list(JOINT_NAMES)
    np.testing.assert_allclose(model.upperPositionLimit[:6], JOINT_LIMITS, atol=1e-12)
    np.testing.assert_allclose(model.lowerPositionLimit[:6], -JOINT_LIMITS, atol=1e-12)
    np.testing.assert_allclose(np.rad2deg(JOINT_LIMITS), [170, 120, 170, 120, 170, 175])
    assert np.all(model.velocityLimit[:6] > 0) and np.all(model.effortLimit[:6] > 0)
    for i in range(1, model.njoints):
        assert model.inertias[i].mass > 0


def test_flange_equals_dh_product(model: pin.Model) -> None:
    data = model.createData()
    base, flange = model.getFrameId("base_link"), model.getFrameId("flange")
    rng = np.random.default_rng(0)
    for q6 in rng.uniform(-JOINT_LIMITS, JOINT_LIMITS, size=(1000, 6)):
        pin.framesForwardKinematics(model, data, arm_q(model, q6))
        pose = data.oMf[base].actInv(data.oMf[flange])
        expected = dh_forward_kinematics(q6)
        np.testing.assert_allclose(pose.translation, expected[:3, 3], atol=1e-9)
        rotation_error = pin.log3(pose.rotation.T @ expected[:3, :3])
        assert np.linalg.norm(rotation_error) < 1e-9


def test_zero_pose_matches_table() -> None:
    flange = dh_forward_kinematics(np.zeros(6))
    np.testing.assert_allclose(flange[:3, 3], [1.346, 0.0, -0.26], atol=1e-12)
    np.testing.assert_allclose(flange[:3, 2], [0, 0, -1], atol=1e-12)


def test_pinocchio_and_dart_agree_on_tcp(model: pin.Model) -> None:
    import dartpy as dart

    skeleton = dart.utils.DartLoader().parseSkeleton(str(ARM_URDF))
    assert skeleton.getRootJoint().getType() == "WeldJoint"
    data = model.createData()
    tcp = model.getFrameId("tcp")
    rng = np.random.default_rng(1)
    dofs = [skeleton.getDof(name).getIndexInSkeleton() for name in JOINT_NAMES]
    for q6 in rng.uniform(-JOINT_LIMITS, JOINT_LIMITS, size=(50, 6)):
        positions = np.zeros(skeleton.getNumDofs())
        positions[dofs] = q6
        skeleton.setPositions(positions)
        pin.framesForwardKinematics(model, data, arm_q(model, q6))
        dart_pose = skeleton.getBodyNode("tcp").getWorldTransform().matrix()
        np.testing.assert_allclose(dart_pose, data.oMf[tcp].homogeneous, atol=1e-9)


@pytest.mark.parametrize("path", [ARM_URDF, SCENE_URDF], ids=lambda p: p.name)
def test_every_urdf_loads_and_steps_without_warnings(path) -> None:
    script = textwrap.dedent(
        f"""
        import dartpy as dart, pinocchio as pin
        pin.buildModelFromUrdf({str(path)!r})
        world = dart.simulation.World()
        skeleton = dart.utils.DartLoader().parseSkeleton({str(path)!r})
        world.addSkeleton(skeleton)
        for _ in range(100):
            world.step()
        print("stepped", skeleton.getNumBodyNodes())
        """
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    output = result.stdout + result.stderr
    assert "stepped" in output
    assert "Warning" not in output and "Error" not in output, output


def _pointing_down_ik(
    model: pin.Model, target: np.ndarray, rng: np.random.Generator, seeds: list
) -> np.ndarray:
    """Joint angles within the limits that put the TCP at ``target`` with the tool axis down, or raise."""
    data = model.createData()
    tcp = model.getFrameId("tcp")

    def residual(q6: np.ndarray) -> np.ndarray:
        pin.framesForwardKinematics(model, data, arm_q(model, q6))
        pose = data.oMf[tcp]
        return np.r_[pose.translation - target, 0.3 * (pose.rotation[:, 2] + [0, 0, 1])]

    starts = seeds + list(rng.uniform(-0.9 * JOINT_LIMITS, 0.9 * JOINT_LIMITS, size=(40, 6)))
    for start in starts:
        fit = least_squares(residual, start, bounds=(-JOINT_LIMITS, JOINT_LIMITS), xtol=1e-12, ftol=1e-12)
        if np.linalg.norm(fit.fun) < 1e-6:
            return fit.x
    raise AssertionError(f"no pointing-down IK solution for {target}")


def test_workspace_grid_reachable_pointing_down(model: pin.Model) -> None:
    data = model.createData()
    tcp = model.getFrameId("tcp")
    rng = np.random.default_rng(2)
    previous: list[np.ndarray] = []
    for target in REACH_GRID:
        q6 = _pointing_down_ik(model, target, rng, previous[-1:])
        previous.append(q6)
        assert np.all(np.abs(q6) <= JOINT_LIMITS + 1e-12)
        pin.framesForwardKinematics(model, data, arm_q(model, q6))
        pose = data.oMf[tcp]
        assert np.linalg.norm(pose.translation - target) < 1e-4
        tilt = np.degrees(np.arccos(np.clip(-pose.rotation[2, 2], -1, 1)))
        assert tilt < 2.0


def test_missing_urdf_names_the_file(tmp_path) -> None:
    missing = tmp_path / "nope.urdf"
    with pytest.raises(RobotModelError, match=r"nope\.urdf.*does not exist"):
        read_urdf(missing)


def test_malformed_urdf_names_the_file_and_problem(tmp_path) -> None:
    broken = tmp_path / "broken.urdf"
    broken.write_text("<robot name='x'><link name='a'></robot")
    with pytest.raises(RobotModelError, match=r"broken\.urdf.*not valid XML"):
        read_urdf(broken)
    not_robot = tmp_path / "other.urdf"
    not_robot.write_text("<sdf/>")
    with pytest.raises(RobotModelError, match=r"other\.urdf.*no <robot>"):
        read_urdf(not_robot)


def test_generator_check_mode_detects_stale_file(tmp_path, monkeypatch) -> None:
    from stack.robot import urdf

    stale = tmp_path / "arm.urdf"
    stale.write_text("<robot/>")
    monkeypatch.setattr(urdf, "ARM_URDF", stale)
    monkeypatch.setattr(urdf, "SCENE_URDF", tmp_path / "scene.urdf")
    assert urdf.main(["--check"]) == 1
    assert urdf.main([]) == 0
    assert urdf.main(["--check"]) == 0
