"""The task's reward modes, chosen by name.

The paper's tiers, their once-per-episode reading, the sparse baseline and a dense reference.

Every mode sees the same thing each step: the TCP-to-target distance ``dis`` [m] and how the step
ended. The paper's penalties (-0.5 for leaving the workspace box or running out of steps) are
shared by all modes.
"""

from __future__ import annotations

import abc
import enum
from dataclasses import dataclass, field

REACH_DISTANCE = 0.01
"""dis at or below which the target counts as reached and the grasp starts [m]."""
PENALTY = -0.5
"""The paper's penalty for leaving the workspace box or reaching the step limit."""
REACH_REWARD = 7.0
"""The paper's reward at dis <= 0.01."""
TIERS: tuple[tuple[float, float], ...] = ((REACH_DISTANCE, REACH_REWARD), (0.05, 5.0), (0.2, 0.1))
"""The paper's tiers (upper bound of dis [m], reward), nearest first: 0.01 < dis <= 0.05 pays 5,
0.05 < dis <= 0.2 pays 0.1."""


class StepOutcome(enum.Enum):
    """How a step ended, as far as the reward is concerned."""

    RUNNING = "running"
    REACHED = "reached"
    OUT_OF_BOUNDS = "out_of_bounds"
    STEP_LIMIT = "step_limit"


def tier_of(dis: float) -> int | None:
    """Index into ``TIERS`` of the tier holding ``dis``, or None beyond the outermost tier."""
    for index, (bound, _) in enumerate(TIERS):
        if dis <= bound:
            return index
    return None


@dataclass
class Reward(abc.ABC):
    """A reward mode; ``reset`` is called at the start of each episode."""

    def reset(self) -> None:  # noqa: B027 - most modes keep no state
        """Forget what was paid in the last episode."""

    def __call__(self, dis: float, outcome: StepOutcome) -> float:
        """Reward for a step that ended at distance ``dis`` [m] with ``outcome``."""
        if outcome in (StepOutcome.OUT_OF_BOUNDS, StepOutcome.STEP_LIMIT):
            return PENALTY
        return self.shaped(dis, outcome)

    @abc.abstractmethod
    def shaped(self, dis: float, outcome: StepOutcome) -> float:
        """The mode's own reward for a step that was not penalised."""


@dataclass
class Hierarchical(Reward):
    """The paper's tiers, paid on every step spent in a tier (eqs. 6-7 read per step)."""

    def shaped(self, dis: float, outcome: StepOutcome) -> float:
        tier = tier_of(dis)
        return 0.0 if tier is None else TIERS[tier][1]


@dataclass
class HierarchicalOnce(Reward):
    """The paper's tiers, each paid once per episode, the first time the TCP enters it.

    Entering a nearer tier also pays any outer tier skipped on the way, so the total for an
    episode that reaches the target is the same however fast it got there.
    """

    paid: set[int] = field(default_factory=set)

    def reset(self) -> None:
        self.paid.clear()

    def shaped(self, dis: float, outcome: StepOutcome) -> float:
        tier = tier_of(dis)
        if tier is None:
            return 0.0
        new = [i for i in range(tier, len(TIERS)) if i not in self.paid]
        self.paid.update(new)
        return sum(TIERS[i][1] for i in new)


@dataclass
class Sparse(Reward):
    """The paper's "traditional" baseline: the penalties and the reward at the target only."""

    def shaped(self, dis: float, outcome: StepOutcome) -> float:
        return REACH_REWARD if dis <= REACH_DISTANCE else 0.0


@dataclass
class Dense(Reward):
    """A reference: minus the distance each step [1/m], plus the reach reward at the target."""

    def shaped(self, dis: float, outcome: StepOutcome) -> float:
        return -dis + (REACH_REWARD if dis <= REACH_DISTANCE else 0.0)


REWARDS: dict[str, type[Reward]] = {
    "hierarchical": Hierarchical,
    "hierarchical_once": HierarchicalOnce,
    "sparse": Sparse,
    "dense": Dense,
}
"""Reward mode name -> class."""


def make_reward(name: str) -> Reward:
    """The reward mode called ``name``.

    Raises:
        ValueError: for an unknown name, listing the known ones.
    """
    if name not in REWARDS:
        raise ValueError(f"unknown reward mode {name!r}; choose one of {sorted(REWARDS)}")
    return REWARDS[name]()
