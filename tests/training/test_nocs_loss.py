"""The symmetry-aware NOCS loss: closed-form rotations, invariance where the shape is symmetric
and only there, masking."""

import math

import pytest
import torch

from training.nocs_loss import SYMMETRY_ROTATIONS, rotations_about_y, symmetric_bin_loss, symmetric_l1_loss

N_BINS = 32
HALF_STEP_RAD = math.pi / SYMMETRY_ROTATIONS
"""A turn between two of the loss's rotations is at most half a step from one of them."""


def _target(n: int = 2, size: int = 8, seed: int = 0) -> torch.Tensor:
    """(n, 3, size, size) NOCS points inside the unit box (radius <= 0.5 about the centre)."""
    g = torch.Generator().manual_seed(seed)
    return 0.5 + 0.35 * (torch.rand((n, 3, size, size), generator=g) - 0.5)


def _turn(target: torch.Tensor, angle: float) -> torch.Tensor:
    c, s = math.cos(angle), math.sin(angle)
    x, y, z = target[:, 0] - 0.5, target[:, 1], target[:, 2] - 0.5
    return torch.stack([c * x + s * z + 0.5, y, -s * x + c * z + 0.5], dim=1)


def test_rotation_by_a_quarter_turn_maps_x_to_minus_z_about_the_box_centre():
    t = torch.tensor([0.9, 0.3, 0.5]).view(1, 3, 1, 1)  # x = +0.4 about the centre
    r = rotations_about_y(t, 4)[1, 0, :, 0, 0]
    torch.testing.assert_close(r, torch.tensor([0.5, 0.3, 0.1]), atol=1e-6, rtol=0)
    torch.testing.assert_close(rotations_about_y(t, 4)[0], t)  # k = 0 is the target itself


@pytest.mark.parametrize("loss", [symmetric_l1_loss, symmetric_bin_loss])
def test_symmetric_instance_loss_is_invariant_to_turning_its_target_about_y(loss):
    target = _target()
    mask = torch.ones(2, 8, 8)
    symmetric = torch.tensor([True, True])
    pred = target.clone() if loss is symmetric_l1_loss else _logits(target)
    base = loss(pred, target, mask, symmetric)
    for k in (1, 7, 20):  # turns that are in the loss's set of rotations: the same loss exactly
        turned = _turn(target, 2 * math.pi * k / SYMMETRY_ROTATIONS)
        torch.testing.assert_close(loss(pred, turned, mask, symmetric), base, atol=1e-5, rtol=0)


def _logits(target: torch.Tensor) -> torch.Tensor:
    """Bin logits peaked (10 nats) on the target's bins."""
    bins = (target * N_BINS).long().clamp(0, N_BINS - 1)
    return 10.0 * torch.nn.functional.one_hot(bins, N_BINS).permute(0, 1, 4, 2, 3).float()


def test_l1_of_a_turn_between_two_rotations_is_bounded_by_the_half_step():
    target = _target()
    mask = torch.ones(2, 8, 8)
    turned = _turn(target, 2 * math.pi / SYMMETRY_ROTATIONS * 0.5)  # worst case: mid-way
    loss = symmetric_l1_loss(target, turned, mask, torch.tensor([True, True]))
    # |x| <= 0.5 * 0.35 * sqrt(2) about the axis: a turn by h moves x and z by at most r * h
    bound = 0.35 / 2 * math.sqrt(2) * HALF_STEP_RAD * 2 / 3  # mean over x, y, z (y never moves)
    assert (loss <= bound + 1e-6).all()


@pytest.mark.parametrize("loss", [symmetric_l1_loss, symmetric_bin_loss])
def test_asymmetric_instance_such_as_a_mug_with_its_handle_is_not_invariant(loss):
    target = _target()
    mask = torch.ones(2, 8, 8)
    asymmetric = torch.tensor([False, False])
    pred = target.clone() if loss is symmetric_l1_loss else _logits(target)
    base = loss(pred, target, mask, asymmetric)
    turned = _turn(target, math.pi / 2)
    assert (loss(pred, turned, mask, asymmetric) > base + 0.02).all()
    # the same turn is free once the instance counts as symmetric (a mug whose handle is hidden)
    torch.testing.assert_close(loss(pred, turned, mask, torch.tensor([True, True])), base, atol=1e-5, rtol=0)


def test_only_mask_pixels_count():
    target = _target(1)
    pred = target.clone()
    pred[:, :, :, 4:] = 0.0  # wrong on the right half
    mask = torch.zeros(1, 8, 8)
    mask[:, :, :4] = 1.0
    assert float(symmetric_l1_loss(pred, target, mask, torch.tensor([False]))) == 0.0
    assert float(symmetric_l1_loss(pred, target, torch.ones(1, 8, 8), torch.tensor([False]))) > 0.1


def test_bin_loss_of_a_confident_right_prediction_is_near_zero_and_of_a_wrong_one_large():
    target = _target(1)
    mask = torch.ones(1, 8, 8)
    right = symmetric_bin_loss(_logits(target), target, mask, torch.tensor([False]))
    wrong = symmetric_bin_loss(_logits(1.0 - target), target, mask, torch.tensor([False]))
    assert float(right) < 0.0015  # exactly log(1 + 31 e^-10) = 0.0014 per pixel
    assert float(wrong) > 5.0
