"""The driver interface's shared logic: lifecycle, clipping, hooks and the registry, on a fake arm."""

from dataclasses import dataclass, field

import numpy as np
import pytest

from stack.drivers import (
    DRIVERS,
    ArmDriver,
    DriverError,
    JointCommand,
    JointState,
    LifecycleError,
    LifecycleState,
    make_driver,
    register_driver,
)
from stack.robot.dh import JOINT_LIMITS


@dataclass
class FakeArm(ArmDriver):
    """An arm that records what reaches it; it stands for hardware in these tests only."""

    written: list[JointCommand] = field(default_factory=list)
    calls: list[str] = field(default_factory=list)
    refuse_activation: bool = False

    def _connect(self) -> None:
        self.calls.append("connect")

    def _disconnect(self) -> None:
        self.calls.append("disconnect")

    def read_state(self) -> JointState:
        positions = self.written[-1].positions if self.written else np.zeros(6)
        return JointState(positions, np.zeros(6), 1.0, 0.0)

    def _write(self, command: JointCommand) -> None:
        self.written.append(command)

    def _on_activate(self) -> None:
        if self.refuse_activation:
            raise LifecycleError("the arm is not ready")
        self.calls.append("activate")

    def _on_deactivate(self) -> None:
        self.calls.append("deactivate")


def test_lifecycle_and_hooks() -> None:
    arm = FakeArm()
    with pytest.raises(LifecycleError, match="connect the driver"):
        arm.activate()
    with arm:
        assert arm.state is LifecycleState.CONFIGURED
        with pytest.raises(LifecycleError, match="configured; activate it"):
            arm.send(JointCommand(np.zeros(6)))
        arm.activate()
        arm.activate()  # already active: the hook does not run twice
        assert arm.state is LifecycleState.ACTIVE
        arm.send(JointCommand(np.full(6, 0.1)))
        arm.deactivate()
        assert arm.state is LifecycleState.INACTIVE
        with pytest.raises(LifecycleError, match="inactive"):
            arm.send(JointCommand(np.zeros(6)))
        arm.deactivate()
        arm.activate()
    assert arm.state is LifecycleState.UNCONFIGURED
    assert arm.calls == ["connect", "activate", "deactivate", "activate", "disconnect"]
    assert len(arm.written) == 1 and arm.diagnostics() == {}


def test_a_refused_activation_leaves_the_state() -> None:
    arm = FakeArm(refuse_activation=True)
    arm.connect()
    with pytest.raises(LifecycleError, match="not ready"):
        arm.activate()
    assert arm.state is LifecycleState.CONFIGURED


def test_send_returns_the_clipped_command() -> None:
    arm = FakeArm()
    arm.connect()
    arm.activate()
    wanted = np.array([10.0, -10.0, 0.5, 0.0, -0.5, 3.2])
    sent = arm.send(JointCommand(wanted, gripper=1.7))
    np.testing.assert_array_equal(sent.positions, np.clip(wanted, -JOINT_LIMITS, JOINT_LIMITS))
    assert sent.gripper == 1.0
    assert arm.written[-1] is sent
    for bad in (np.zeros(5), np.array([0.0, np.nan, 0, 0, 0, 0])):
        with pytest.raises(DriverError):
            arm.send(JointCommand(bad))
    with pytest.raises(DriverError, match="NaN"):
        arm.send(JointCommand(np.zeros(6), gripper=float("inf")))
    with pytest.raises(DriverError, match="not a number"):
        arm.send(JointCommand(np.zeros(6), gripper="open"))  # type: ignore[arg-type]
    with pytest.raises(DriverError, match="not an array of numbers"):
        arm.send(JointCommand(["a"] * 6))  # type: ignore[arg-type]
    assert len(arm.written) == 1
    # Lists and integers are commands too; the gripper comes back a float, its range clipped.
    sent = arm.send(JointCommand([0, 1, 2, 3, 4, 5], gripper=-2))  # type: ignore[arg-type]
    np.testing.assert_array_equal(sent.positions, np.clip(np.arange(6.0), -JOINT_LIMITS, JOINT_LIMITS))
    assert sent.gripper == 0.0 and type(sent.gripper) is float


def test_registry() -> None:
    with pytest.raises(DriverError, match=r"unknown driver 'nope'; choose one of \["):
        make_driver("nope")
    register_driver("fake", f"{__name__}:FakeArm")
    try:
        arm = make_driver("fake", refuse_activation=True)
        assert isinstance(arm, FakeArm) and arm.refuse_activation
    finally:
        DRIVERS.pop("fake")
    assert {"sim", "kuka_rsi"} <= set(DRIVERS)
