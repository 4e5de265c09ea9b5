"""Each reward mode pays exactly the paper's values on both sides of every tier boundary."""

import pytest

from stack.policy.rewards import PENALTY, REWARDS, StepOutcome, make_reward

RUN = StepOutcome.RUNNING
EPS = 1e-9

# (dis, hierarchical, sparse): the paper's eqs. 6-7 at and around each boundary.
BOUNDARIES = [
    (0.0, 7.0, 7.0),
    (0.01, 7.0, 7.0),
    (0.01 + EPS, 5.0, 0.0),
    (0.05, 5.0, 0.0),
    (0.05 + EPS, 0.1, 0.0),
    (0.2, 0.1, 0.0),
    (0.2 + EPS, 0.0, 0.0),
    (1.5, 0.0, 0.0),
]


@pytest.mark.parametrize(("dis", "tiered", "sparse"), BOUNDARIES)
def test_tiers_on_both_sides_of_each_boundary(dis: float, tiered: float, sparse: float) -> None:
    assert make_reward("hierarchical")(dis, RUN) == tiered
    assert make_reward("sparse")(dis, RUN) == sparse
    assert make_reward("hierarchical_once")(dis, RUN) >= tiered  # first entry pays skipped tiers too
    assert make_reward("dense")(dis, RUN) == pytest.approx(-dis + (7.0 if dis <= 0.01 else 0.0))


@pytest.mark.parametrize("mode", sorted(REWARDS))
@pytest.mark.parametrize("outcome", [StepOutcome.OUT_OF_BOUNDS, StepOutcome.STEP_LIMIT])
def test_penalties_fire_in_every_mode(mode: str, outcome: StepOutcome) -> None:
    reward = make_reward(mode)
    for dis in (0.0, 0.03, 0.1, 0.5):
        assert reward(dis, outcome) == PENALTY


def test_per_step_reading_pays_every_step_in_a_tier() -> None:
    reward = make_reward("hierarchical")
    assert [reward(0.03, RUN) for _ in range(3)] == [5.0, 5.0, 5.0]


def test_once_reading_pays_each_tier_once_per_episode() -> None:
    reward = make_reward("hierarchical_once")
    assert reward(0.5, RUN) == 0.0
    assert reward(0.15, RUN) == 0.1
    assert reward(0.15, RUN) == 0.0
    assert reward(0.03, RUN) == 5.0
    assert reward(0.1, RUN) == 0.0  # back out and in again: nothing more
    assert reward(0.03, RUN) == 0.0
    assert reward(0.005, StepOutcome.REACHED) == 7.0
    reward.reset()
    assert reward(0.15, RUN) == 0.1


def test_once_reading_pays_skipped_tiers_on_a_jump() -> None:
    reward = make_reward("hierarchical_once")
    assert reward(0.04, RUN) == pytest.approx(5.1)


def test_unknown_mode_lists_the_known_ones() -> None:
    with pytest.raises(ValueError, match="hierarchical_once"):
        make_reward("shaped")
