"""The closed-loop controller on the tabletop with a bundled play policy."""

import numpy as np
import pytest
import torch

pytest.importorskip("mujoco")

from vls.control import ControllerConfig, Event, StateKeypoints, VLSController
from vls.envs.tabletop.env import TabletopEnv
from vls.evaluation.episode import action_space
from vls.rewards.compiler import compile_instruction
from vls.rewards.program import compile_program
from vls.steering import preset
from vls.training import checkpoint
from vls.training.runner import PolicyRunner

POLICY = "tabletop-play-diffusion"


@pytest.fixture(scope="module")
def ckpt():
    return checkpoint.load(POLICY)


def _episode(runner, env, steps):
    obs, _ = env.reset(seed=4)
    acts = []
    for _ in range(steps):
        a = runner.act(obs)
        acts.append(a)
        obs, *_ = env.step(a)
    return np.stack(acts)


def _controller(ckpt, env, steering, config=None, program=None, fallback=None, seed=3):
    env.reset(seed=4)
    source = StateKeypoints(env)
    table = source.table()
    program = program or compile_instruction("open the drawer", table)
    c = VLSController(ckpt, steering, action_space("tabletop", ckpt), config, seed=seed)
    c.begin(program, source, fallback=fallback, seed=seed)
    return c


def test_guidance_off_one_particle_is_the_frozen_policy(ckpt):
    env = TabletopEnv("open-drawer")
    runner = PolicyRunner(ckpt, 3)
    runner.reset(3)
    base = _episode(runner, env, 24)
    c = _controller(ckpt, env, preset("base"), ControllerConfig(steer_eta=0.0))
    steered = _episode(c, env, 24)
    assert np.array_equal(base, steered)
    assert len(c.trace) == 3 and all(r["particle"] == 0 for r in c.trace)


def test_steering_raises_the_stage_reward(ckpt):
    env = TabletopEnv("open-drawer", ood="position")
    off = _controller(ckpt, env, preset("vls", particles=4, guidance_scale=0.0, fk=False,
                                        repulsion_scale=0.0))
    _episode(off, env, 32)
    on = _controller(ckpt, env, preset("vls", particles=4))
    _episode(on, env, 32)
    r_off = np.mean([r["reward"] for r in off.trace])
    r_on = np.mean([r["reward"] for r in on.trace])
    assert r_on > r_off + 0.02, (r_on, r_off)


def test_a_reward_that_fails_at_run_time_falls_back_and_the_episode_goes_on(ckpt):
    env = TabletopEnv("open-drawer")
    env.reset(seed=4)
    table = StateKeypoints(env).table()
    good = compile_instruction("open the drawer", table)
    data = good.to_dict()
    data["stages"][0]["source"] = "def reward(traj, kp):\n    return reach(traj, kp[40])\n"
    bad = compile_program(data, run_checks=False)  # passes the static check, fails when run
    c = _controller(ckpt, env, preset("vls", particles=2), program=bad)
    _episode(c, env, 24)  # no fallback: unsteered chunks, stage skipped, goes on
    assert c.failures and "index" in c.failures[0].lower()
    assert c.trace[0]["reward_failed"] and c.stage == 1
    assert any(d["event"] == Event.REWARD_FAILED for d in c.decisions)
    c = _controller(ckpt, env, preset("vls", particles=2), program=bad, fallback=good)
    _episode(c, env, 24)  # with the compiler's program as fallback: steered on with it
    assert len(c.failures) == 1 and c.program is good
    assert np.isfinite([r["reward"] for r in c.trace[1:]]).all()


def test_a_program_that_breaks_its_bounds_only_when_steering_falls_back(ckpt):
    """Harmless on the checker's sample, over the element bound at the steering batch: the
    chunk is steered by the fallback program and the reason reaches the episode summary."""
    env = TabletopEnv("open-drawer")
    env.reset(seed=4)
    good = compile_instruction("open the drawer", StateKeypoints(env).table())
    data = good.to_dict()
    data["stages"][0]["source"] = ("def reward(traj, kp):\n    if traj.shape[0] < 4:\n"
                                   "        x = torch.zeros(size=(100000, 100000))\n"
                                   "    return reach(traj, kp[0])\n")
    bad = compile_program(data)  # the checker's B = 4 passes
    c = _controller(ckpt, env, preset("vls", particles=2), program=bad, fallback=good)
    _episode(c, env, 16)
    summary = c.summary()
    assert summary["reward_failures"] == 1 and c.program is good
    assert "'zeros' would make a tensor of 10000000000" in summary["reward_failure_reasons"][0]


class _Points:
    """A keypoint source whose one point the test moves by hand."""

    def __init__(self):
        self.xyz = torch.tensor([[0.0, 0.6, 0.02]])

    def table(self):
        from vls.rewards.program import Keypoint

        return [Keypoint(0, "red cube", (0.0, 0.6, 0.02))]

    def positions(self):
        return self.xyz.clone()


def test_gripper_events_grasp_and_drop(ckpt):
    env = TabletopEnv("lift-red")
    env.reset(seed=4)
    pts = _Points()
    program = compile_instruction("lift the red cube", pts.table())
    c = VLSController(ckpt, preset("vls", particles=2), action_space("tabletop", ckpt))
    c.begin(program, pts)
    hand = torch.tensor([0.0, 0.6, 0.03])
    close = np.array([0, 0, 0, 1.0])
    settle = c.config.grasp_settle
    c.executed = [np.array([0, 0, 0, -1.0])] + [close] * (settle - 1)
    assert c._execution_events(pts.positions(), hand) == []  # the fingers are still shutting
    c.executed = [close]
    assert c._execution_events(pts.positions(), hand) == [Event.CLOSED] and c.held == 0
    c.executed = [close] * settle
    assert c._execution_events(pts.positions(), hand) == []  # one close, one event
    c._apply(Event.CLOSED, 0.5)
    assert c.stage == 1  # grasped: on to lifting
    c.executed = [np.array([0, 0, 0, 1.0])]
    pts.xyz = torch.tensor([[0.0, 0.6, 0.02]])
    away = torch.tensor([0.0, 0.6, 0.2])  # the hand went up, the cube stayed
    assert c._execution_events(pts.positions(), away) == [Event.DROPPED]
    c._apply(Event.DROPPED, 0.5)
    assert c.stage == 0  # back to the grasp
    c.executed = [np.array([0, 0, 0, -1.0])] + [close] * settle
    assert c._execution_events(pts.positions(), away) == []  # closing far from anything
    # a close released before it settles is no grasp
    c.executed = [np.array([0, 0, 0, -1.0])] + [close] * (settle - 1) + [-close] + [close]
    assert c._execution_events(pts.positions(), hand) == []


def test_move_gain_raises_the_ceiling_of_the_stages_that_move_what_is_held(ckpt):
    """`move_gain`: the lift (no gripper event) starts at move_gain * lambda_max / 2; the
    grasp (ends with a close) and a re-grasp after a drop at lambda_max / 2."""
    env = TabletopEnv("lift-red")
    env.reset(seed=4)
    pts = _Points()
    program = compile_instruction("lift the red cube", pts.table())
    assert [s.gripper for s in program.stages] == ["close", None]
    config = ControllerConfig(lambda_max=8.0, move_gain=1.5)
    c = VLSController(ckpt, preset("vls", particles=2), action_space("tabletop", ckpt), config)
    c.begin(program, pts)
    assert c.strength.current == 4.0  # the grasp
    c._apply(Event.CLOSED, 0.5)
    assert c.stage == 1 and c.strength.current == 6.0  # the lift
    c._apply(Event.DROPPED, 0.5)
    assert c.stage == 0 and c.strength.current == 4.0
    with pytest.raises(ValueError, match="move_gain"):
        ControllerConfig(move_gain=-1.0)


def test_min_progress_makes_a_creeping_stage_stall_and_strengthen_its_guidance(ckpt):
    """`min_progress`: every stage's trigger counts a rise only past that margin, so a reward
    creeping up by 0.01 a chunk stalls after `patience` chunks and the manager's retry raises
    lambda; without it the same rewards are new bests and lambda follows the schedule."""
    pts = _Points()
    program = compile_instruction("lift the red cube", pts.table())

    def run(config):
        c = VLSController(ckpt, preset("vls", particles=2), action_space("tabletop", ckpt),
                          config)
        c.begin(program, pts)
        c._apply(Event.CLOSED, 0.5)  # to the lift, whose trigger is new
        events = []
        for r in (0.10, 0.11, 0.12, 0.13):
            c.strength.update(r)
            e = c.trigger.update(r)
            events.append(e)
            if e is not None:
                c._apply(e, r)
        return events, c

    creep, c = run(ControllerConfig(lambda_max=8.0, patience=3, min_progress=0.05))
    assert c.trigger.min_gain == 0.05 and creep == [None, None, None, Event.STALL]
    assert c.strength.boost == 1.5
    plain, p = run(ControllerConfig(lambda_max=8.0, patience=3))
    assert plain == [None] * 4 and p.strength.boost == 1.0
    with pytest.raises(ValueError, match="min_progress"):
        ControllerConfig(min_progress=1.0)


def test_a_suite_s_min_progress_reaches_every_steered_method(monkeypatch):
    """No suite sets `min_progress` (a dev knob: `trace_episode.py --set min_progress=0.05`);
    where one does, `for_suite` hands it to the controller as it does `patience`."""
    import dataclasses

    import vls.envs.suites as suites
    from vls.evaluation.methods import for_suite, get_method

    original = suites.get_suite
    assert original("tabletop").min_progress is None
    monkeypatch.setattr(suites, "get_suite",
                        lambda n: dataclasses.replace(original(n), min_progress=0.05))
    assert for_suite(get_method("vls"), "tabletop").controller.min_progress == 0.05
    assert for_suite(get_method("no-prior"), "tabletop").controller.min_progress == 0.05


def test_finger_signal_grasps_and_drops(ckpt):
    """With the state's finger joints named, a close is a grasp only if the fingers stopped
    apart (something is between them), and the fingers shutting while closed is a drop."""
    from dataclasses import replace

    env = TabletopEnv("lift-red")
    env.reset(seed=4)
    pts = _Points()
    program = compile_instruction("lift the red cube", pts.table())
    cfg = ControllerConfig(finger_gap=(0, 1), grasp_distance=0.09)
    c = VLSController(ckpt, preset("vls", particles=2), action_space("tabletop", ckpt), cfg)
    c.begin(program, pts)
    near = torch.tensor([0.0, 0.6, 0.08])  # 6 cm from the keypoint: a rim grasp
    close, settle = np.array([0, 0, 0, 1.0]), cfg.grasp_settle
    state = np.zeros(ckpt.config.obs_dim, np.float32)
    c.state = state.copy()  # fingers shut to nothing: an empty hand
    c.executed = [np.array([0, 0, 0, -1.0])] + [close] * settle
    assert c._execution_events(pts.positions(), near) == [] and c.held is None
    assert c.closes_judged == 1  # judged, and not a grasp
    c.state[:2] = (0.011, -0.011)  # 2.2 cm apart: holding
    c.executed = [np.array([0, 0, 0, -1.0])] + [close] * settle
    assert c._execution_events(pts.positions(), near) == [Event.CLOSED] and c.held == 0
    assert c.closes_judged == 2
    c.executed = [close]
    assert c._execution_events(pts.positions(), near) == []  # still held
    # the fingers shut further on a thin rim, but the object moves with the hand: still held
    c.state[:2] = (0.001, -0.001)
    c.executed = [close]
    pts.xyz = pts.xyz + torch.tensor([0.0, 0.0, 0.05])
    assert c._execution_events(pts.positions(), near + torch.tensor([0.0, 0.0, 0.05])) == []
    assert c.held == 0
    # the hand moved on and the keypoint stayed (still within drop_distance): slipped out, the
    # fingers closed on nothing
    c.executed = [close]
    assert c._execution_events(pts.positions(), near + torch.tensor([0.02, 0.0, 0.05])) == [
        Event.DROPPED] and c.held is None
    pts.xyz = torch.tensor([[0.0, 0.6, 0.02]])
    # without the finger signal the same 6 cm close is no grasp at the default distance
    plain = VLSController(ckpt, preset("vls", particles=2), action_space("tabletop", ckpt))
    plain.begin(program, pts)
    plain.state = state
    plain.executed = [np.array([0, 0, 0, -1.0])] + [close] * settle
    assert plain._execution_events(pts.positions(), near) == []
    # one index that is the opening itself (Meta-World's state[3], the fingers' distance apart
    # over 0.1 m): a puck holds it at 0.39-0.47, an empty close shuts it to 0.26-0.30
    one = VLSController(ckpt, preset("vls", particles=2), action_space("tabletop", ckpt),
                        replace(cfg, finger_gap=(3,), hold_gap=0.34))
    one.begin(program, pts)
    one.state = state.copy()
    one.state[3] = 0.28
    one.executed = [np.array([0, 0, 0, -1.0])] + [close] * settle
    assert one._execution_events(pts.positions(), near) == [] and one.held is None
    one.state[3] = 0.45
    one.executed = [np.array([0, 0, 0, -1.0])] + [close] * settle
    assert one._execution_events(pts.positions(), near) == [Event.CLOSED] and one.held == 0
    for bad in ((7, 8, 9), (), (-1,)):
        with pytest.raises(ValueError, match="finger_gap"):
            replace(cfg, finger_gap=bad)
    for field in ("follow_m", "hold_gap"):  # a config from a user's file: a clear error
        with pytest.raises(ValueError, match=field):
            replace(cfg, **{field: float("nan")})


class _TwoPoints(_Points):
    """The grasped cube's centre and, nearer the hand, a point on what it stands beside."""

    def __init__(self):
        self.xyz = torch.tensor([[0.0, 0.6, 0.02], [0.0, 0.64, 0.03]])

    def table(self):
        from vls.rewards.program import Keypoint

        return [Keypoint(0, "red cube", (0.0, 0.6, 0.02)),
                Keypoint(1, "stove point 1", (0.0, 0.64, 0.03))]


def test_a_close_grasps_the_stage_s_own_keypoint_not_the_nearest_of_all(ckpt):
    """The hand shuts on the cube's side, 3 cm from a point of the stove beside it and 5 cm
    from the cube's centre, which the grasp stage reads: the cube is held, and it rising
    with the hand away from the stove is no drop (the nearest of all held the stove, and
    the drop restarted the grasp: LIBERO spatial dev seed 1020)."""
    env = TabletopEnv("lift-red")
    env.reset(seed=4)
    pts = _TwoPoints()
    program = compile_instruction("lift the red cube", pts.table())
    assert program.stages[0].keypoints_read() == {0}
    cfg = ControllerConfig(finger_gap=(0, 1), grasp_distance=0.09)
    c = VLSController(ckpt, preset("vls", particles=2), action_space("tabletop", ckpt), cfg)
    c.begin(program, pts)
    hand = torch.tensor([0.0, 0.65, 0.04])
    assert torch.linalg.vector_norm(pts.xyz - hand, dim=1).argmin() == 1
    c.state = np.zeros(ckpt.config.obs_dim, np.float32)
    c.state[:2] = (0.011, -0.011)  # the fingers stopped apart: holding
    close = np.array([0, 0, 0, 1.0])
    c.executed = [np.array([0, 0, 0, -1.0])] + [close] * cfg.grasp_settle
    assert c._execution_events(pts.positions(), hand) == [Event.CLOSED] and c.held == 0
    c._apply(Event.CLOSED, 0.5)
    up = torch.tensor([0.0, 0.0, 0.06])
    for _ in range(2):  # the cube rises with the hand; the stove stays
        pts.xyz[0] += up
        hand = hand + up
        c.executed = [close]
        assert c._execution_events(pts.positions(), hand) == [] and c.held == 0
    # a stage that reads nothing near the hand: the nearest of all, as before
    far = _TwoPoints()
    far.xyz[0] = torch.tensor([0.5, 0.0, 0.02])
    other = VLSController(ckpt, preset("vls", particles=2), action_space("tabletop", ckpt), cfg)
    other.begin(program, far)
    other.state = c.state.copy()
    other.executed = [np.array([0, 0, 0, -1.0])] + [close] * cfg.grasp_settle
    hand = torch.tensor([0.0, 0.65, 0.04])
    assert other._execution_events(far.positions(), hand) == [Event.CLOSED] and other.held == 1


def test_libero_methods_read_the_fingers():
    pytest.importorskip("libero.libero")
    from vls.evaluation.methods import for_suite, get_method

    m = for_suite(get_method("vls"), "libero-spatial")
    assert m.controller.finger_gap == (7, 8) and m.controller.grasp_distance == 0.09
    # LIBERO's dev-tuned guidance (vls.envs.suites): its own ceiling, per-dimension gradients
    assert m.controller.lambda_max == 16.0 and m.steering.grad_norm == "unit-dim"
    assert m.controller.hold_gap == 0.0035  # a rim can hold the fingers only 4 mm apart
    assert m.controller.base_floor == 0.5  # guidance alive until the stage is done
    assert m.controller.patience == 3 and m.steering.grip_gain == 3.0
    plain = get_method("vls")
    assert plain.steering.grip_gain == 1.0 and plain.controller.patience == 6
    assert for_suite(get_method("no-prior"), "libero-spatial").steering.grad_norm == "unit-dim"
    assert for_suite(get_method("vls"), "tabletop") == get_method("vls")


def test_metaworld_methods_read_the_fingers_opening():
    """Meta-World's state[3] is the fingers' opening (over 0.1 m): a puck holds it at 0.39-0.47,
    an empty close shuts it to 0.26-0.30 (measured; vls.envs.suites)."""
    pytest.importorskip("metaworld")
    from vls.evaluation.methods import for_suite, get_method

    c = for_suite(get_method("vls"), "metaworld").controller
    assert c.finger_gap == (3,) and c.hold_gap == 0.34
    assert c.grasp_settle == 20 and c.drop_distance == 0.14 and c.reward_steps == 8
    assert for_suite(get_method("no-prior"), "metaworld").controller.finger_gap == (3,)


def test_manager_queries_are_bounded(ckpt):
    class Counting:
        name = "counting"

        def __init__(self):
            self.calls = 0

        def decide(self, event, context):
            from vls.control import Decision

            self.calls += 1
            return Decision("retry")

    env = TabletopEnv("open-drawer")
    env.reset(seed=4)
    source = StateKeypoints(env)
    manager = Counting()
    c = VLSController(ckpt, preset("vls", particles=2), action_space("tabletop", ckpt),
                      ControllerConfig(max_queries=3), manager=manager)
    c.begin(compile_instruction("open the drawer", source.table()), source)
    for _ in range(6):
        c._apply(Event.STALL, 0.1)
    assert manager.calls == 3 and c.queries == 3
    assert [d["manager"] for d in c.decisions] == ["counting"] * 3 + ["offline"] * 3


def test_reward_steps_scores_only_the_executed_actions(ckpt, monkeypatch):
    env = TabletopEnv("open-drawer")
    asked = []
    c = _controller(ckpt, env, preset("vls", particles=2), ControllerConfig(reward_steps=4))
    real = type(c.program).stage_reward

    def spy(self, s, space, position, keypoints=None, steps=None):
        asked.append(steps)
        return real(self, s, space, position, keypoints, steps)

    monkeypatch.setattr(type(c.program), "stage_reward", spy)
    _episode(c, env, 8)
    assert asked and set(asked) == {4}
    with pytest.raises(ValueError, match="reward_steps"):
        ControllerConfig(reward_steps=0)

