import math

import pytest
import torch

from vls.rewards.decoding import (
    AbsoluteEEF,
    DecodingError,
    DeltaEEF,
    JointSpace,
    Normalizer,
    fit_gain,
)


def test_delta_eef_golden_path_and_gripper():
    chunk = torch.tensor([[[1.0, 0.0, 0.0, -1.0], [0.5, -1.0, 2.0, 1.0]]])  # [1, 2, 4]
    traj = DeltaEEF(step_m=0.01).decode(chunk, torch.tensor([0.0, 0.6, 0.2]))
    expected = torch.tensor([[[0.0, 0.6, 0.2], [0.01, 0.6, 0.2], [0.015, 0.59, 0.21]]])
    assert torch.allclose(traj.positions, expected)  # a[2] = 2 is clipped to 1, as the env does
    assert traj.positions.shape == (1, 3, 3) and traj.gripper.tolist() == [[-1.0, 1.0]]


def test_delta_eef_gain_bounds_and_normaliser():
    chunk = torch.full((2, 5, 4), 1.0)
    space = DeltaEEF(step_m=0.01, gain=0.5, bounds=((-1, -1, 0.0), (0.02, 1, 1)))
    traj = space.decode(chunk, torch.zeros(2, 3))
    assert torch.allclose(traj.positions[0, :, 0], torch.tensor([0, 0.005, 0.01, 0.015, 0.02,
                                                                 0.02]))  # clamped at 0.02
    norm = Normalizer.from_min_max([-2, -2, -2, -1], [2, 2, 2, 1])
    assert norm.scale == (2.0, 2.0, 2.0, 1.0) and norm.offset == (0.0, 0.0, 0.0, 0.0)
    half = DeltaEEF(normalizer=norm).decode(torch.full((1, 1, 4), 0.25), torch.zeros(3))
    assert torch.allclose(half.positions[0, 1], torch.full((3,), 0.005))


def test_decoding_is_differentiable():
    chunk = torch.zeros(3, 4, 4, requires_grad=True)
    traj = DeltaEEF().decode(chunk, torch.zeros(3))
    traj.positions[:, -1, 0].sum().backward()
    assert torch.allclose(chunk.grad[..., 0], torch.full((3, 4), 0.01))
    assert torch.equal(chunk.grad[..., 1:], torch.zeros(3, 4, 3))


def test_fit_gain_recovers_the_lag():
    actions = torch.rand(5, 20, 4) * 2 - 1
    steps = 0.7 * 0.01 * actions[..., :3]
    positions = torch.cat([torch.zeros(5, 1, 3), torch.cumsum(steps, dim=1)], dim=1)
    assert fit_gain(actions, positions) == pytest.approx(0.7, rel=1e-4)
    with pytest.raises(DecodingError, match="never move"):
        fit_gain(torch.zeros(1, 3, 4), torch.zeros(1, 4, 3))


def test_absolute_and_joint_space():
    a = torch.tensor([[[0.1, 0.2, 0.3, 1.0]]])
    traj = AbsoluteEEF().decode(a, torch.zeros(3))
    assert torch.allclose(traj.positions[0, 1], torch.tensor([0.1, 0.2, 0.3]))

    def planar_fk(q):  # two 0.5 m links in the xy plane, z = 0
        x = 0.5 * torch.cos(q[..., 0]) + 0.5 * torch.cos(q[..., 0] + q[..., 1])
        y = 0.5 * torch.sin(q[..., 0]) + 0.5 * torch.sin(q[..., 0] + q[..., 1])
        return torch.stack([x, y, torch.zeros_like(x)], dim=-1)

    space = JointSpace(fk=planar_fk, joints=2, gripper_index=2)
    q = torch.tensor([[[0.0, math.pi / 2, -1.0]]], requires_grad=True)
    traj = space.decode(q, torch.tensor([1.0, 0.0, 0.0]))
    assert torch.allclose(traj.positions[0, 1], torch.tensor([0.5, 0.5, 0.0]), atol=1e-6)
    traj.positions[0, 1, 0].backward()
    assert q.grad[0, 0, 1] == pytest.approx(-0.5)  # dx/dq2 = -0.5 sin(q1 + q2)


def test_shape_errors():
    with pytest.raises(DecodingError, match=r"\[B, T, 4\]"):
        DeltaEEF().decode(torch.zeros(2, 3, 7), torch.zeros(3))
    with pytest.raises(DecodingError, match="current position"):
        DeltaEEF().decode(torch.zeros(2, 3, 4), torch.zeros(3, 3))
