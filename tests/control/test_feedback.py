"""Adaptive strength, triggers and the offline stage manager: analytic cases."""

import itertools
import math

import numpy as np
import pytest

from vls.control import (
    AdaptiveStrength,
    Event,
    OfflineStageManager,
    SchmittTrigger,
    StageContext,
    ThresholdTrigger,
    adaptive_lambda,
)
from vls.rewards.program import Keypoint, RewardProgram, Stage


def test_adaptive_lambda_golden_numbers():
    assert adaptive_lambda(0.4, 0.4, 2.0) == pytest.approx(1.0)  # sigmoid(0) = 1/2
    assert adaptive_lambda(0.0, 0.4, 2.0) == pytest.approx(2.0 / (1 + math.exp(-1)))
    assert adaptive_lambda(0.8, 0.4, 2.0) == pytest.approx(2.0 / (1 + math.exp(1)))
    # R_base floored: a near-zero first reward does not switch guidance off at R_t = 0.1
    assert adaptive_lambda(0.1, 1e-6, 2.0, base_floor=0.05) == pytest.approx(
        2.0 / (1 + math.exp(1)))
    with pytest.raises(ValueError, match="finite"):
        adaptive_lambda(float("nan"), 0.5, 1.0)


def test_a_far_first_chunk_does_not_switch_guidance_off():
    """A stage that starts far from its goal (first reward ~0) keeps guiding until its reward
    is well up: the controller's R_base floor. At the old floor 0.05, lambda at R = 0.3 was
    0.7 % of lambda_max and multi-stage programs stalled half-way."""
    from vls.control import ControllerConfig

    cfg = ControllerConfig()
    s = AdaptiveStrength(cfg.lambda_max, base_floor=cfg.base_floor)
    s.update(0.0)
    assert s.update(0.3) > 0.25 * cfg.lambda_max
    assert s.update(0.9) < 0.05 * cfg.lambda_max  # and still lets the policy finish


def test_lambda_falls_as_the_reward_improves():
    s = AdaptiveStrength(2.0)
    assert s.current == 1.0  # first chunk of a stage
    lams = [s.update(r) for r in (0.2, 0.3, 0.5, 0.7, 0.9)]
    assert all(b < a for a, b in itertools.pairwise(lams))
    assert s.update(0.05) > lams[0]  # worse than the stage's first chunk: stronger
    fixed = AdaptiveStrength(2.0, adaptive=False)
    assert {fixed.update(r) for r in (0.1, 0.5, 0.9)} == {1.0}
    s.new_stage()
    s.strengthen(1.5, cap=4.0)
    assert s.boost == 1.5 and s.update(0.3) == pytest.approx(1.5)


def test_a_stage_s_scale_multiplies_its_ceiling():
    """`new_stage(scale)`: the stage's first chunk at scale * lambda_max / 2, its schedule and
    its retries' cap under scale * lambda_max; the next stage starts from its own scale."""
    s = AdaptiveStrength(8.0)
    s.new_stage(1.5)
    assert s.current == 6.0
    plain = AdaptiveStrength(8.0)
    for r in (0.2, 0.4, 0.1):
        assert s.update(r) == pytest.approx(1.5 * plain.update(r))
    s.strengthen(10.0, cap=4.0)
    assert s.current == 0.5 * 8.0 * 1.5 * 4.0  # capped at the stage's own ceiling, not 8's
    s.new_stage()
    assert s.current == 4.0 and s.update(0.3) == pytest.approx(AdaptiveStrength(8.0).update(0.3))
    with pytest.raises(ValueError, match="scale"):
        s.new_stage(float("nan"))


def test_schmitt_trigger_does_not_chatter_on_noisy_rewards():
    rng = np.random.default_rng(0)
    for centre in (0.8, 0.6):  # noise around either threshold
        trig = SchmittTrigger(high=0.8, low=0.6, patience=10**6)
        rewards = np.clip(centre + 0.08 * rng.standard_normal(400), 0, 1)
        events = [trig.update(float(r)) for r in rewards]
        n = sum(e is not None for e in events)
        flat = ThresholdTrigger(0.8, 0.6)
        m = sum(flat.update(float(r)) is not None for r in rewards)
        # hysteresis: crossings of the whole band only, far fewer than the memoryless trigger
        band = 0
        state = False
        for r in rewards:
            if not state and r > 0.8:
                state, band = True, band + 1
            elif state and r < 0.6:
                state, band = False, band + 1
        assert n == band and n < m / 4


def test_the_no_schmitt_ablation_changes_only_the_hysteresis():
    """One threshold both ways; otherwise the Schmitt trigger's events: no REINFORCE on every
    low chunk (each would retry and raise lambda), STALL after `patience` as before."""
    flat = ThresholdTrigger(0.8, 0.6, patience=3)
    assert [flat.update(r) for r in (0.5, 0.7, 0.85, 0.9, 0.75, 0.5, 0.85)] == [
        None, None, Event.ADVANCE, None, Event.REINFORCE, None, Event.ADVANCE]
    flat = ThresholdTrigger(0.8, 0.6, patience=3)
    schmitt = SchmittTrigger(0.8, 0.6, patience=3)
    low = (0.3, 0.2, 0.25, 0.3, 0.35, 0.2)
    assert [flat.update(r) for r in low] == [schmitt.update(r) for r in low] == [
        None, None, None, Event.STALL, None, None]


def test_schmitt_events_and_stall():
    trig = SchmittTrigger(0.8, 0.6, patience=3)
    assert [trig.update(r) for r in (0.5, 0.7, 0.85, 0.9, 0.7, 0.5)] == [
        None, None, Event.ADVANCE, None, None, Event.REINFORCE]
    trig = SchmittTrigger(0.8, 0.6, patience=3)
    assert [trig.update(r) for r in (0.3, 0.2, 0.25, 0.3)] == [None, None, None, Event.STALL]
    assert [trig.update(r) for r in (0.35, 0.2)] == [None, None]  # a new best resets patience


def test_stall_fires_in_the_band_and_while_a_satisfied_stage_waits_for_its_gripper():
    """A grasp stage's reward rose above `high` (ADVANCE: the manager holds for the close) and
    then hung in the band while the policy never closed (LIBERO dev seed 1022, next to the
    ramekin: 22 chunks at R 0.62-0.73, lambda 1.3-1.6). Nothing fired before; now STALL
    does, every `patience` chunks without a new best, and the manager retries."""
    trig = SchmittTrigger(0.8, 0.6, patience=3)
    assert [trig.update(r) for r in (0.5, 0.85, 0.72, 0.7, 0.66, 0.69, 0.7, 0.64)] == [
        None, Event.ADVANCE, None, None, Event.STALL, None, None, Event.STALL]
    trig = SchmittTrigger(0.8, 0.6, patience=3)  # in the band, never above it
    assert [trig.update(r) for r in (0.7, 0.75, 0.72, 0.7, 0.74)] == [
        None, None, None, None, Event.STALL]


def test_a_reward_creeping_up_by_less_than_min_gain_stalls_as_a_flat_one_does():
    """The carry of the bowl to the stove (LIBERO goal, `position`, dev seed 1020) rose by
    0.01-0.03 a chunk for 18 chunks, every one a new best, so nothing fired and lambda stayed
    at 5-6 while the hand crept 1-3 cm a chunk. With `min_gain` a rise counts only when it
    clears the last best by that much."""
    creep = (0.16, 0.18, 0.19, 0.21, 0.24, 0.25, 0.26, 0.28)
    plain = SchmittTrigger(0.8, 0.6, patience=3)
    assert [plain.update(r) for r in creep] == [None] * 8
    for kind in (SchmittTrigger, ThresholdTrigger):
        trig = kind(0.8, 0.6, patience=3, min_gain=0.05)
        assert [trig.update(r) for r in creep] == [
            None, None, None, Event.STALL, None, None, None, Event.STALL]
    fast = SchmittTrigger(0.8, 0.6, patience=3, min_gain=0.05)
    assert [fast.update(r) for r in (0.1, 0.2, 0.3, 0.4)] == [None] * 4
    with pytest.raises(ValueError, match="min_gain"):
        SchmittTrigger(0.8, 0.6, min_gain=1.0)


def _program(grippers):
    return RewardProgram("t", [Keypoint(0, "cube", (0.0, 0.6, 0.02))],
                         [Stage(f"s{i}", "", gripper=g) for i, g in enumerate(grippers)])


def test_offline_manager_rules():
    m = OfflineStageManager()
    prog = _program([None, "close", None, "open"])

    def decide(event, stage):
        return m.decide(event, StageContext(prog, stage, 0, 0.9))

    assert decide(Event.ADVANCE, 0).action == "advance"
    assert decide(Event.ADVANCE, 1).action == "hold"  # a grasp stage ends with the grasp
    assert decide(Event.CLOSED, 1).action == "advance"
    assert decide(Event.CLOSED, 0).action == "hold"
    assert decide(Event.OPENED, 3).action == "hold"  # last stage
    d = decide(Event.OPENED, 2)  # let go while carrying: grasp again
    assert (d.action, d.stage) == ("goto", 1)
    d = decide(Event.DROPPED, 2)
    assert (d.action, d.stage) == ("goto", 1)
    assert decide(Event.STALL, 2).action == "retry"
    assert decide(Event.REINFORCE, 0).action == "retry"
    assert decide(Event.REWARD_FAILED, 0).action == "advance"
    assert decide(Event.ADVANCE, 3).action == "hold"
