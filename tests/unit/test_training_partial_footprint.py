"""The partial-footprint augmentation (``training.embedded.train.partial_footprint``): what a camera that
sees an object's front only measures, one footprint side shortened, the height never."""

from __future__ import annotations

import torch

from training.embedded.train import PARTIAL_FOOTPRINT_RANGE, augment, partial_footprint


def _boxes(n: int) -> torch.Tensor:
    return torch.tensor([[0.06, 0.05, 0.04]]).repeat(n, 1)


def test_one_footprint_side_is_shortened_within_the_range_and_the_height_kept() -> None:
    ext = _boxes(4000)
    out = partial_footprint(ext, 0.5, torch.Generator().manual_seed(0))
    ratio = out / ext
    assert torch.equal(ratio[:, 2], torch.ones(4000))
    shortened = (ratio[:, :2] < 1.0).sum(dim=1)
    assert int(shortened.max()) == 1  # never both sides of one box
    lo, hi = PARTIAL_FOOTPRINT_RANGE
    assert float(ratio[:, :2].min()) >= lo and float(ratio[:, :2].max()) <= hi
    share = float((shortened == 1).float().mean())
    assert 0.45 < share < 0.55
    x_share = float((ratio[:, 0] < 1).float().sum() / (shortened == 1).sum())
    assert 0.45 < x_share < 0.55  # either side, as often


def test_none_and_all_fractions() -> None:
    ext = _boxes(100)
    assert torch.equal(partial_footprint(ext, 0.0, torch.Generator().manual_seed(1)), ext)
    out = partial_footprint(ext, 1.0, torch.Generator().manual_seed(1))
    assert bool(((out[:, :2] < ext[:, :2]).sum(dim=1) == 1).all())


def test_augment_applies_it_only_when_asked() -> None:
    rgb = torch.zeros(64, 64, 64, 3, dtype=torch.uint8)
    mask = torch.ones(64, 64, 64, dtype=torch.bool)
    ext = _boxes(64)
    _, plain = augment(rgb, mask, ext, torch.Generator().manual_seed(2))
    assert float((plain / ext).min()) >= 0.95  # the +-5% jitter alone
    _, partial = augment(rgb, mask, ext, torch.Generator().manual_seed(2), partial=1.0)
    assert float((partial[:, :2] / ext[:, :2]).min()) < 0.9
