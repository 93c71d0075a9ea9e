"""Per-member running observation statistics against direct mean/variance of all data seen."""

from __future__ import annotations

import pytest
import torch

from rl import PopulationObservationNormaliser


def test_running_statistics_equal_statistics_of_all_batches_per_member():
    generator = torch.Generator().manual_seed(0)
    normaliser = PopulationObservationNormaliser(2, 3)
    batches = [torch.randn(2, n, 3, generator=generator, dtype=torch.float64) * 5 + 2
               for n in (4, 1, 17, 9)]
    for batch in batches:
        normaliser.update(batch)
    everything = torch.cat(batches, dim=1)
    torch.testing.assert_close(normaliser.mean, everything.mean(dim=1))
    torch.testing.assert_close(normaliser.variance, everything.var(dim=1, correction=0))
    assert normaliser.count.tolist() == [31.0, 31.0]
    normalised = normaliser(everything)
    torch.testing.assert_close(normalised.mean(dim=1), torch.zeros(2, 3, dtype=torch.float64))
    torch.testing.assert_close(normalised.var(dim=1, correction=0),
                               torch.ones(2, 3, dtype=torch.float64), rtol=1e-6, atol=1e-6)


def test_members_do_not_share_statistics_and_values_are_clipped():
    normaliser = PopulationObservationNormaliser(2, 1, clip=3.0)
    normaliser.update(torch.tensor([[[0.0], [2.0]], [[100.0], [100.0]]]))
    assert normaliser.mean[:, 0].tolist() == [1.0, 100.0]
    assert normaliser.variance[:, 0].tolist() == [1.0, 0.0]
    out = normaliser(torch.tensor([[[11.0]], [[100.5]]]))
    assert out[0, 0, 0].item() == 3.0  # (11 - 1) / 1 = 10, clipped to 3
    assert out[1, 0, 0].item() == 3.0  # 0.5 / sqrt(1e-8), clipped


def test_identity_before_any_update_and_member_round_trip():
    normaliser = PopulationObservationNormaliser(3, 2)
    x = torch.randn(3, 4, 2)
    torch.testing.assert_close(normaliser(x), x.clamp(-10, 10), rtol=1e-7, atol=1e-7)
    normaliser.update(torch.randn(3, 5, 2))
    other = PopulationObservationNormaliser(1, 2)
    other.load_member_state_dict(0, normaliser.member_state_dict(2))
    torch.testing.assert_close(other(x[2:]), normaliser(x)[2:], rtol=0, atol=0)
    with pytest.raises(ValueError, match="observation_dim|population"):
        normaliser.update(torch.randn(3, 5, 4))
