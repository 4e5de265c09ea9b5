"""JointLimits: the merged joint box is never empty and never lets a joint move away from its range."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stack.ik_qp import InvalidConfig, JointLimits, Kinematics
from stack.robot.dh import JOINT_LIMITS
from stack.robot.urdf import JOINT_VELOCITY_LIMITS

LIMITS = JointLimits.from_kinematics(Kinematics(), margin=0.02)
DT = 0.05


def joint_states(outside: float) -> st.SearchStrategy[np.ndarray]:
    """Joint states from `outside` [rad] below to `outside` above the hard limits, ends included."""
    per_joint = [
        st.one_of(
            st.floats(-limit - outside, limit + outside),
            st.sampled_from([-limit, limit, -limit + 0.02, limit - 0.02, -limit - outside, limit + outside]),
        )
        for limit in JOINT_LIMITS
    ]
    return st.tuples(*per_joint).map(np.array)


def test_margin_shrinks_the_dh_range() -> None:
    np.testing.assert_allclose(LIMITS.upper, JOINT_LIMITS - 0.02)
    np.testing.assert_allclose(LIMITS.lower, -JOINT_LIMITS + 0.02)
    np.testing.assert_allclose(LIMITS.velocity, JOINT_VELOCITY_LIMITS)


def test_too_wide_margin_is_refused() -> None:
    with pytest.raises(InvalidConfig, match=r"limit margin 3\.0 rad is wider"):
        JointLimits.from_kinematics(Kinematics(), margin=3.0)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(q=joint_states(outside=0.5), dt=st.sampled_from([0.001, 0.01, 0.05, 0.2]))
def test_box_is_feasible_and_never_points_away(q: np.ndarray, dt: float) -> None:
    low, high = LIMITS.box(q, dt)
    assert np.all(low <= high)
    reach = LIMITS.velocity * dt
    assert np.all(low >= -reach) and np.all(high <= reach)
    for dq in (low, high, (low + high) / 2):
        after = q + dq
        inside = (q >= LIMITS.lower) & (q <= LIMITS.upper)
        # Started inside: stays inside (to rounding).
        assert np.all(after[inside] >= LIMITS.lower[inside] - 1e-12)
        assert np.all(after[inside] <= LIMITS.upper[inside] + 1e-12)
        # Started outside: gets closer, by the full speed or into the range.
        before_out = LIMITS.distance_outside(q)
        after_out = LIMITS.distance_outside(after)
        gain = before_out - after_out
        expected = np.minimum(before_out, reach)
        np.testing.assert_allclose(gain[~inside], expected[~inside], atol=1e-12)


def test_box_inside_the_range_is_velocity_box_and_range() -> None:
    q = np.zeros(6)
    low, high = LIMITS.box(q, DT)
    np.testing.assert_allclose(high, LIMITS.velocity * DT)
    np.testing.assert_allclose(low, -LIMITS.velocity * DT)
    near = LIMITS.upper - 0.01
    low, high = LIMITS.box(near, DT)
    np.testing.assert_allclose(high, 0.01, atol=1e-12)
    np.testing.assert_allclose(low, -LIMITS.velocity * DT)
