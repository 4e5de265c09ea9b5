"""The answering loop's logic, packet by packet: limits, counters, trips and holds (no sockets)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stack.drivers.kuka_rsi import RsiConfig
from stack.drivers.kuka_rsi.answer_loop import COUNTERS, STATE, Answerer, Session, limit_correction
from stack.drivers.kuka_rsi.protocol import build_rob, parse_sen
from stack.robot.dh import JOINT_LIMITS

START = np.array([0.0, -30.0, 100.0, 0.0, 20.0, 0.0])
CYCLE_NS = 4_000_000
LOWER, UPPER = np.rad2deg(-JOINT_LIMITS), np.rad2deg(JOINT_LIMITS)


class Controller:
    """Feeds an ``Answerer`` the packets a controller would send, with the clock under the test's control."""

    def __init__(self, answerer: Answerer, start: np.ndarray = START) -> None:
        self.answerer = answerer
        self.setpoint = start.copy()
        self.start = start
        self.ipoc = 1000
        self.now = 10**18
        self.delay = 0
        """The controller's late count ``Delay D`` in the packets."""
        self.answers: list[np.ndarray] = []

    def packet(self, ipoc: int | None = None) -> bytes:
        aspos = self.start + (self.answers[-1] if self.answers else 0.0)
        return build_rob(self.ipoc if ipoc is None else ipoc, aspos, aspos, delay=self.delay)

    def cycle(self, *extra: bytes, send: bool = True, age_ns: int = 0) -> np.ndarray | None:
        """One cycle: the packet (unless ``send`` is False), then ``extra`` datagrams; the answer's AK."""
        datagrams = [(self.packet(), self.now - age_ns, "controller")] if send else []
        datagrams += [(data, self.now, "controller") for data in extra]
        answer = self.answerer.handle(datagrams, self.now) if datagrams else None
        if not datagrams:
            self.answerer.idle(self.now)
        answered_ipoc, self.ipoc = self.ipoc, (self.ipoc + 4) % 2**32
        self.now += CYCLE_NS
        if answer is None:
            return None
        reply, sender = answer
        assert sender == "controller"
        sen = parse_sen(reply)
        assert sen.ipoc == answered_ipoc and sen.sen_type == "ImFree"
        self.answers.append(sen.corrections)
        return sen.corrections

    def answered(self) -> np.ndarray:
        """One cycle that must be answered; the answer's AK."""
        answer = self.cycle()
        assert answer is not None
        return answer

    def counters(self) -> dict[str, int]:
        record = np.zeros(1, STATE)
        self.answerer.publish(record)
        return dict(zip(COUNTERS, (int(v) for v in record["counters"][0]), strict=True))


@pytest.fixture
def rig() -> Controller:
    return Controller(Answerer(RsiConfig(max_step_deg=0.1, miss_limit=5)))


def test_holds_until_following(rig: Controller) -> None:
    for _ in range(5):
        np.testing.assert_array_equal(rig.cycle(), np.zeros(6))
    np.testing.assert_array_equal(rig.answerer.reference, START)
    rig.answerer.set_control(1, True, START + 1.0)
    np.testing.assert_allclose(rig.answered(), np.full(6, 0.1))


def test_steps_are_limited_and_reach_the_target(rig: Controller) -> None:
    rig.cycle()
    target = START + np.array([1.0, -0.55, 0.0, 2.0, 0.05, -3.0])
    rig.answerer.set_control(1, True, target)
    corrections = [np.zeros(6)] + [rig.cycle() for _ in range(40)]
    steps = np.abs(np.diff(np.array(corrections), axis=0))
    assert steps.max() <= 0.1 + 1e-12
    np.testing.assert_allclose(START + corrections[-1], target, atol=1e-9)
    # A6, the largest move, went at the full step: 30 cycles for its 3 deg; the others kept pace with
    # it, so that every axis arrived in the same cycle along a straight line in joint space (to within
    # a few grid steps: each cycle aims afresh from where the previous one's rounding left it).
    assert np.count_nonzero(steps[:, 5] > 0.1 - 1e-9) == 30
    line = (target - START) * np.minimum(np.arange(41) / 30, 1.0)[:, None]
    np.testing.assert_allclose(np.array(corrections), line, rtol=0, atol=1e-3)


def test_a_hold_keeps_the_correction_the_answers_carry_and_a_new_set_point_ends_it(rig: Controller) -> None:
    rig.cycle()
    rig.answerer.set_control(1, True, START + 1.0)
    moving = [rig.answered() for _ in range(3)]
    # The driver read the arm's position one answer ago; the hold takes the loop's own, so that
    # the step already sent is not undone.
    rig.answerer.set_control(1, True, START + moving[1], hold=True)
    for _ in range(5):
        np.testing.assert_array_equal(rig.answered(), moving[-1])
    rig.answerer.set_control(1, True, START + moving[1] * 10, hold=True)  # still held: ignored
    np.testing.assert_array_equal(rig.answered(), moving[-1])
    rig.answerer.set_control(1, True, START + 1.0)
    np.testing.assert_allclose(rig.answered(), moving[-1] + 0.1)


def test_never_leads_outside_the_joint_ranges(rig: Controller) -> None:
    rig.cycle()
    rig.answerer.set_control(1, True, np.array([1e3, -1e3, 1e3, -1e3, 1e3, -1e3]))
    rig.answerer.max_step = 50.0
    for _ in range(20):
        absolute = START + rig.cycle()
        assert np.all(absolute >= LOWER - 1e-9) and np.all(absolute <= UPPER + 1e-9)
    np.testing.assert_allclose(absolute, np.where([1, 0, 1, 0, 1, 0], UPPER, LOWER), atol=1e-4)


def test_step_is_whole_resolution_steps() -> None:
    answerer = Answerer(RsiConfig(max_step_deg=0.12345))
    assert answerer.max_step == pytest.approx(0.1234)


def test_counts_duplicates_out_of_order_and_malformed(rig: Controller) -> None:
    rig.cycle()
    duplicate = rig.packet()
    rig.cycle(duplicate)  # the packet, then itself again
    old = rig.packet(ipoc=rig.ipoc - 8)
    assert rig.cycle(b"<Rob>garbage") is not None
    rig.cycle(old)
    assert rig.cycle(send=False) is None
    counts = rig.counters()
    assert counts["duplicate"] == 1 and counts["out_of_order"] == 1 and counts["malformed"] == 1
    assert counts["received"] == 4 + 3 and counts["answered"] == 4


def test_newest_of_a_backlog_is_answered_and_old_ones_are_stale(rig: Controller) -> None:
    rig.cycle()
    first, second = rig.packet(), rig.packet(ipoc=rig.ipoc + 4)
    rig.ipoc += 4
    answer = rig.answerer.handle([(first, rig.now, "c"), (second, rig.now, "c")], rig.now)
    assert answer is not None and parse_sen(answer[0]).ipoc == rig.ipoc
    assert rig.counters()["stale"] == 1


def test_a_packet_that_waited_a_cycle_is_not_answered(rig: Controller) -> None:
    rig.cycle()
    rig.answerer.set_control(1, True, START + 5.0)
    assert rig.cycle(age_ns=CYCLE_NS) is None
    assert rig.counters()["stale"] == 1
    # The controller missed a cycle, so the next answer repeats the correction it may still hold.
    np.testing.assert_array_equal(rig.cycle(), np.zeros(6))
    assert rig.counters()["missed"] == 1
    np.testing.assert_allclose(rig.answered(), np.full(6, 0.1))


def test_a_rise_in_the_controllers_late_count_repeats_the_last_correction(rig: Controller) -> None:
    rig.cycle()
    rig.answerer.set_control(1, True, START + 5.0)
    first = rig.cycle()
    aspos = START + first
    late = build_rob(rig.ipoc, aspos, aspos, delay=1)
    rig.ipoc += 4
    answer = rig.answerer.handle([(late, rig.now, "controller")], rig.now)
    assert answer is not None
    np.testing.assert_array_equal(parse_sen(answer[0]).corrections, first)
    assert rig.answerer.controller_delay == 1


def test_missed_cycles_from_ipoc_gaps_and_trip(rig: Controller) -> None:
    rig.cycle()
    rig.answerer.set_control(1, True, START + 5.0)
    rig.cycle()
    for _ in range(3):
        rig.cycle(send=False)
    rig.cycle()
    assert rig.counters()["missed"] == 3 and not rig.answerer.tripped
    held = rig.cycle()
    for _ in range(6):
        rig.ipoc += 4
    assert rig.cycle() is not None
    counts = rig.counters()
    assert rig.answerer.tripped and counts["trips"] == 1 and counts["missed"] == 9
    # Tripped: the answers hold the last correction although the set-point is further on.
    for _ in range(5):
        np.testing.assert_array_equal(rig.cycle(), held)
    # A new activation clears the trip.
    rig.answerer.set_control(2, True, START + 5.0)
    assert np.all(rig.cycle() > held)


def test_silence_trips_without_any_packet(rig: Controller) -> None:
    rig.cycle()
    rig.answerer.set_control(1, True, START + 5.0)
    held = rig.cycle()
    for _ in range(5):
        rig.cycle(send=False)
    # Five silent cycles after the last packet: four missed, the fifth packet may still be on its way.
    assert not rig.answerer.tripped
    rig.cycle(send=False)
    assert rig.answerer.tripped and rig.answerer.consecutive_missed == 5
    np.testing.assert_array_equal(rig.cycle(), held)


@pytest.mark.parametrize("unanswered", ["malformed", "duplicate", "stale"])
def test_datagrams_without_an_answer_trip_as_silence_does(rig: Controller, unanswered: str) -> None:
    """A stream of packets none of which is answered leaves the controller unanswered: it trips."""
    rig.cycle()
    rig.answerer.set_control(1, True, START + 5.0)
    held = rig.cycle()
    last = rig.ipoc - 4
    for _ in range(6):
        if unanswered == "malformed":
            rig.cycle(b"<Rob><IPOC>garbage</IPOC></Rob>", send=False)
        elif unanswered == "duplicate":
            rig.cycle(rig.packet(ipoc=last), send=False)
        else:
            rig.cycle(age_ns=CYCLE_NS)
    assert rig.answerer.tripped and rig.answerer.consecutive_missed == 5
    assert rig.counters()["trips"] == 1 and rig.counters()["answered"] == 2
    np.testing.assert_array_equal(rig.cycle(), held)


def test_ipoc_wraps_at_32_bits() -> None:
    rig = Controller(Answerer(RsiConfig(miss_limit=5)))
    rig.ipoc = 2**32 - 8
    for _ in range(4):
        assert rig.cycle() is not None
    assert rig.ipoc == 8 and rig.counters()["missed"] == 0
    late = rig.packet(ipoc=2**32 - 4)
    rig.cycle(late)
    assert rig.counters()["out_of_order"] == 1


def test_stop_following_holds(rig: Controller) -> None:
    rig.cycle()
    rig.answerer.set_control(1, True, START + 5.0)
    for _ in range(3):
        held = rig.cycle()
    rig.answerer.set_control(2, False, START + 5.0)
    for _ in range(3):
        np.testing.assert_array_equal(rig.cycle(), held)


vectors = st.lists(st.floats(-400, 400, allow_nan=False), min_size=6, max_size=6).map(np.array)


@given(
    start=st.lists(st.floats(-100, 100, allow_nan=False), min_size=6, max_size=6).map(np.array),
    events=st.lists(
        st.tuples(st.sampled_from(["send", "skip", "dup", "old", "junk", "stale", "setpoint"]), vectors),
        max_size=60,
    ),
    max_step=st.floats(0.0001, 5.0),
)
@settings(max_examples=150, deadline=None)
def test_no_answer_ever_exceeds_the_step_or_the_ranges(
    start: np.ndarray, events: list[tuple[str, np.ndarray]], max_step: float
) -> None:
    start = np.round(start, 4)
    answerer = Answerer(RsiConfig(max_step_deg=max_step, miss_limit=4))
    rig = Controller(answerer, start)
    rig.cycle()
    answerer.set_control(1, True, start)
    previous = np.zeros(6)
    for kind, vector in events:
        if kind == "setpoint":
            answerer.set_control(answerer.generation + (vector[0] > 0), True, vector)
            continue
        extra = {"dup": (rig.packet(),), "old": (rig.packet(ipoc=rig.ipoc - 12),), "junk": (b"<Rob/>",)}
        answer = rig.cycle(
            *extra.get(kind, ()), send=kind != "skip", age_ns=CYCLE_NS if kind == "stale" else 0
        )
        if answer is None:
            continue
        assert np.abs(answer - previous).max() <= answerer.max_step + 1e-9
        absolute = start + answer
        assert np.all(absolute >= LOWER - 1e-9) and np.all(absolute <= UPPER + 1e-9)
        previous = answer


@given(
    correction=vectors,
    setpoint=vectors,
    reference=vectors.map(lambda v: np.clip(v, -150, 150)),
    step=st.floats(1e-4, 10),
)
def test_limit_correction_property(
    correction: np.ndarray, setpoint: np.ndarray, reference: np.ndarray, step: float
) -> None:
    step = round(step, 4) or 1e-4
    reference, correction = np.round(reference, 4), np.round(correction, 4)
    new = limit_correction(correction, setpoint, reference, LOWER, UPPER, step)
    moved = new - correction
    # No axis moves more than the step, rounding included, and the result is on the packets' grid.
    assert np.abs(moved).max() <= step + 1e-9
    np.testing.assert_allclose(new, np.round(new, 4), rtol=0, atol=1e-9)
    target = np.clip(setpoint, LOWER, UPPER) - reference
    # Never overshoots the target.
    assert np.all(np.abs(new - target) <= np.abs(correction - target) + 1e-9)
    # One factor for all axes: the move keeps its direction, to within the grid (the range, rounded
    # inward onto the grid, may shift the target by one grid step too).
    want = target - correction
    largest = np.abs(want).max()
    scale = min(1.0, step / largest) if largest > 0 else 0.0
    assert np.all(np.abs(moved - want * scale) <= 3e-4 + 1e-9)
    # A correction inside the range stays inside it, rounding included ...
    inside = (reference + correction <= UPPER) & (reference + correction >= LOWER)
    assert np.all((reference + new <= UPPER + 1e-9)[inside]) and np.all(
        (reference + new >= LOWER - 1e-9)[inside]
    )
    # ... and, when the whole move is within a step, gets to the target: the grid point next to it
    # on the near side, or the next one inside the range.
    if inside.all() and largest <= step:
        assert np.all(np.abs(new - target) <= 1e-4 + 1e-9)


def test_a_step_limited_on_one_axis_keeps_the_direction_of_the_move() -> None:
    """Clamped axis by axis, the move would turn in joint space, and the TCP would leave its straight path."""
    correction = np.array([0.5, -0.2, 1.0, 0.0, 0.3, -0.7])
    want = np.array([2.0, -0.35, 0.05, 1.3, -0.0123, 0.0])
    new = limit_correction(correction, START + correction + want, START, LOWER, UPPER, 0.1)
    moved = new - correction
    # A1, the largest, moves the full step; the others a twentieth of their way, as A1 does.
    assert moved[0] == pytest.approx(0.1, abs=1e-9)
    np.testing.assert_allclose(moved, want / 20, rtol=0, atol=1e-4 + 1e-9)
    assert np.abs(moved).max() <= 0.1 + 1e-9
    # The ratios between the axes are the wanted ones, to within the grid.
    np.testing.assert_allclose(moved[1:] / moved[0], want[1:] / want[0], rtol=0, atol=2e-3)


def test_a_range_limit_off_the_packets_grid_is_never_passed_by_rounding() -> None:
    """2 rad is 114.59155... deg: rounding a correction to 4 decimals must round toward the inside."""
    upper, lower = np.full(6, np.rad2deg(2.0)), np.full(6, -np.rad2deg(2.0))
    new = limit_correction(np.zeros(6), np.full(6, 200.0), np.zeros(6), lower, upper, 200.0)
    assert np.all(new <= upper) and new[0] == pytest.approx(114.5915)
    new = limit_correction(np.zeros(6), np.full(6, -200.0), np.zeros(6), lower, upper, 200.0)
    assert np.all(new >= lower) and new[0] == pytest.approx(-114.5915)


@pytest.mark.parametrize("start", ["ipoc_back", "late_count_falls"])
def test_a_new_rsi_session_starts_the_correction_again_from_zero(start: str) -> None:
    """The old correction is relative to the old session's start: sent again, it would jump the arm."""
    rig = Controller(Answerer(RsiConfig(max_step_deg=0.1, miss_limit=5)))
    rig.cycle()
    rig.answerer.set_control(1, True, START + 5.0)
    late = 3
    for _ in range(20):  # the controller has counted some late answers in this session
        aspos = START + rig.answers[-1]
        assert rig.cycle(build_rob(rig.ipoc, aspos, aspos, delay=late), send=False) is not None
    moved = rig.answers[-1].copy()
    assert moved.max() > 1.0
    # RSI again, at the position the arm reached; the controller's correction starts at zero.
    here = START + moved
    rig.ipoc = 500 if start == "ipoc_back" else rig.ipoc + 40_000
    late = late if start == "ipoc_back" else 0
    first = rig.cycle(build_rob(rig.ipoc, here, here, delay=late), send=False)
    assert first is not None
    np.testing.assert_array_equal(first, np.zeros(6))
    assert rig.answerer.tripped and rig.counters()["trips"] == 1
    np.testing.assert_array_equal(rig.answerer.reference, here)
    # Activated again, it follows from there, a step at a time.
    rig.answerer.set_control(2, True, START + 5.0)
    second = rig.cycle(build_rob(rig.ipoc, here, here, delay=late), send=False)
    assert second is not None and 0 < second.max() <= 0.1 + 1e-9


def moved_and_left(late: int = 3) -> tuple[Controller, Session]:
    """A loop that moved the arm in a session with ``late`` late answers, and its last ``Session``."""
    rig = Controller(Answerer(RsiConfig(max_step_deg=0.1, miss_limit=5)))
    rig.delay = late
    rig.cycle()
    rig.answerer.set_control(1, True, START + 5.0)
    for _ in range(20):
        rig.answered()
    latest = rig.answerer.latest
    assert latest is not None and rig.answers[-1].max() > 1.0
    return rig, Session(latest, rig.answerer.reference.copy(), rig.answerer.correction.copy())


@pytest.mark.parametrize("gap", [3, 30])
def test_a_loop_seeded_with_the_session_the_controller_still_runs_holds_its_correction(gap: int) -> None:
    """Connected again within one RSI session: a zero correction would jump the arm back to its start."""
    old, session = moved_and_left()
    held = old.answers[-1].copy()
    rig = Controller(Answerer(RsiConfig(max_step_deg=0.1, miss_limit=5), session=session))
    rig.answers = [held]
    # The controller went on, counting each of the gap's cycles without an answer as late.
    rig.ipoc = old.ipoc + 4 * (gap - 1)
    rig.delay = old.delay + gap - 1
    np.testing.assert_array_equal(rig.answered(), held)
    np.testing.assert_array_equal(rig.answerer.reference, START)
    # The gap counts as missed cycles, and trips when it reaches the miss limit.
    counts = rig.counters()
    assert counts["missed"] == gap - 1 and rig.answerer.tripped == (gap - 1 >= 5)
    np.testing.assert_array_equal(rig.answered(), held)
    # Activated at the position held, it stays there, then moves on a step at a time.
    rig.answerer.set_control(1, True, START + held)
    np.testing.assert_array_equal(rig.answered(), held)
    rig.answerer.set_control(2, True, START + 5.0)
    step = rig.answered() - held
    assert 0 < step.max() <= 0.1 + 1e-9


@pytest.mark.parametrize("start", ["ipoc_back", "late_count_falls", "late_count_did_not_rise"])
def test_a_seeded_loop_in_a_new_rsi_session_starts_from_zero(start: str) -> None:
    """The seed's correction is relative to the old session's start: sent to a new one, it would jump."""
    old, session = moved_and_left(late=3)
    here = START + old.answers[-1]
    rig = Controller(Answerer(RsiConfig(max_step_deg=0.1, miss_limit=5), session=session), start=here)
    if start == "ipoc_back":
        rig.ipoc, rig.delay = 500, 3
    elif start == "late_count_falls":
        rig.ipoc, rig.delay = old.ipoc + 40, 0
    else:
        # A KRC's IPOC is a clock, so a new session's goes on forward; its late count starts
        # again, but need not fall below the old one's: it did not rise with the gap.
        rig.ipoc, rig.delay = old.ipoc + 40_000, 3
    np.testing.assert_array_equal(rig.answered(), np.zeros(6))
    np.testing.assert_array_equal(rig.answerer.reference, here)
    assert rig.answerer.tripped and rig.counters()["trips"] == 1
