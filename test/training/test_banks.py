"""Memory banks: first in, first out, normalised and detached; hard-negative selection."""

from __future__ import annotations

import torch

from labcl_ros.training.banks import MemoryBank, hard_negatives


def rows(values: list[float]) -> torch.Tensor:
    """Vectors whose first coordinate identifies them (all positive, so normalising keeps order)."""
    return torch.tensor([[v, 1.0] for v in values])


def ids(bank: MemoryBank) -> list[float]:
    entries = bank.entries()
    return [round(float(a / b), 4) for a, b in entries]


def test_empty_bank_has_no_entries() -> None:
    bank = MemoryBank(4, 2)
    assert len(bank) == 0 and bank.entries().shape == (0, 2)


def test_bank_counts_only_filled_entries_then_drops_the_oldest() -> None:
    bank = MemoryBank(4, 2)
    bank.push(rows([1, 2]))
    assert len(bank) == 2 and ids(bank) == [1, 2]
    bank.push(rows([3]))
    assert ids(bank) == [1, 2, 3]
    bank.push(rows([4, 5, 6]))
    assert len(bank) == 4 and ids(bank) == [3, 4, 5, 6]
    bank.push(rows([7, 8, 9, 10, 11, 12]))  # more than the bank holds: the newest four stay
    assert ids(bank) == [9, 10, 11, 12]


def test_bank_stores_normalised_detached_copies_and_round_trips() -> None:
    bank = MemoryBank(3, 2)
    source = torch.tensor([[3.0, 4.0]], requires_grad=True)
    bank.push(source)
    assert not bank.entries().requires_grad
    assert torch.allclose(bank.entries(), torch.tensor([[0.6, 0.8]]))
    source.data.zero_()
    assert torch.allclose(bank.entries(), torch.tensor([[0.6, 0.8]]))
    bank.push(rows([5, 6, 7]))
    copy = MemoryBank(3, 2)
    copy.load_state_dict(bank.state_dict())
    assert torch.equal(copy.entries(), bank.entries()) and len(copy) == 3
    copy.push(rows([8]))
    bank.push(rows([8]))
    assert torch.equal(copy.entries(), bank.entries())


def test_hard_negatives_are_the_top_two_percent_of_background_by_junction_probability() -> None:
    n = 200
    z = torch.arange(n, dtype=torch.float32)[:, None].repeat(1, 2)
    probability = torch.rand(n, generator=torch.Generator().manual_seed(0))
    is_junction = torch.zeros(n, dtype=torch.bool)
    is_junction[torch.argsort(probability, descending=True)[:3]] = True  # the most confident cells are junctions
    picked = hard_negatives(z, probability, ~is_junction, 0.02)
    background = torch.nonzero(~is_junction).flatten()
    expected = background[torch.argsort(probability[background], descending=True)[:4]]  # ceil(0.02 * 197) = 4
    assert picked[:, 0].long().tolist() == expected.tolist()
    assert not torch.any(is_junction[picked[:, 0].long()])


def test_hard_negatives_of_an_all_junction_batch_are_none() -> None:
    picked = hard_negatives(torch.ones(5, 3), torch.rand(5), torch.zeros(5, dtype=torch.bool), 0.02)
    assert picked.shape == (0, 3)
