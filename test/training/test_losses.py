"""Each LaB-CL loss against a plain loop-by-loop transcription of its equation."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from labcl_ros.harness.reference_losses import balanced_contrastive_reference
from labcl_ros.training.losses import balanced_contrastive, logit_compensated_ce, regression_loss

TAU = 0.1


def dot(a: list[float], b: list[float]) -> float:
    return sum(x * y for x, y in zip(a, b))


def reference(anchors, labels, prototypes, bank, bank_labels, tau, form):
    """Eq. 1/2 and eq. 3 written out: loops over anchors, classes and members. "printed" keeps
    anchor i in its own class's term, sum and count; "bcl" leaves it out of both."""
    z = anchors.double().tolist()
    y = labels.tolist()
    c = prototypes.double().tolist()
    m = bank.double().tolist()
    my = bank_labels.tolist()
    classes = range(len(c))
    a_members = {k: [j for j in range(len(z)) if y[j] == k] for k in classes}
    m_members = {k: [j for j in range(len(m)) if my[j] == k] for k in classes}
    cl_total, pull_total = 0.0, 0.0
    for i in range(len(z)):
        denominator = 0.0
        for k in classes:
            size = len(a_members[k]) + len(m_members[k]) + 1
            leave_out = form == "bcl" and k == y[i]
            if leave_out:
                size -= 1
            inner = sum(math.exp(dot(z[i], z[j]) / tau) for j in a_members[k] if not (leave_out and j == i))
            inner += sum(math.exp(dot(z[i], m[j]) / tau) for j in m_members[k])
            inner += math.exp(dot(z[i], c[k]) / tau)
            denominator += inner / size
        positives = [z[j] for j in a_members[y[i]] if j != i] + [m[j] for j in m_members[y[i]]] + [c[y[i]]]
        assert len(positives) == len(a_members[y[i]]) + len(m_members[y[i]])
        cl_total += -sum(math.log(math.exp(dot(z[i], p) / tau) / denominator) for p in positives) / len(positives)
        pull_total += sum((dot(z[i], p) - 1.0) ** 2 for p in positives) / len(positives)
    return cl_total / len(z), pull_total / len(z)


def unit(*shape: int, generator: torch.Generator) -> torch.Tensor:
    return F.normalize(torch.randn(*shape, generator=generator), dim=-1)


CASES = {
    "both classes, bank": ([0, 1, 1, 0, 0, 1, 0], [1, 1, 0, 1, 0]),
    "class 1 missing from the batch": ([0, 0, 0, 0], [1, 0, 1]),
    "class 0 missing, empty bank": ([1, 1, 1], []),
    "single anchor": ([1], [0, 1]),
    "no bank (shape space)": ([0, 1, 0, 1, 1, 0], None),
}


# TAU's rows are shifted by their bound 1 / tau; at 0.01 the denominator takes the log-sum-exp route.
TEMPERATURES = [TAU, 0.01]


@pytest.mark.parametrize("tau", TEMPERATURES)
@pytest.mark.parametrize("denominator", ["printed", "bcl"])
@pytest.mark.parametrize("name", sorted(CASES))
def test_balanced_contrastive_and_attraction_match_the_equations(name: str, denominator: str, tau: float) -> None:
    generator = torch.Generator().manual_seed(len(name))
    anchor_labels, bank_labels = CASES[name]
    anchors = unit(len(anchor_labels), 5, generator=generator)
    prototypes = unit(2, 5, generator=generator)
    labels = torch.tensor(anchor_labels)
    if bank_labels is None:
        bank, bank_y = None, None
        ref_bank, ref_bank_y = torch.zeros(0, 5), torch.zeros(0, dtype=torch.long)
    else:
        bank = unit(len(bank_labels), 5, generator=generator)
        bank_y = torch.tensor(bank_labels, dtype=torch.long)
        ref_bank, ref_bank_y = bank, bank_y
    cl, pull = balanced_contrastive(anchors, labels, prototypes, bank, bank_y, tau, attraction=True,
                                    denominator=denominator)
    expected_cl, expected_pull = reference(anchors, labels, prototypes, ref_bank, ref_bank_y, tau, denominator)
    assert cl.item() == pytest.approx(expected_cl, abs=1e-5, rel=1e-6)
    assert pull.item() == pytest.approx(expected_pull, abs=1e-5)


@pytest.mark.parametrize("tau", TEMPERATURES)
@pytest.mark.parametrize("denominator", ["printed", "bcl"])
@pytest.mark.parametrize("name", sorted(CASES))
def test_the_hand_written_backward_pass_matches_autograd(name: str, denominator: str, tau: float) -> None:
    """The denominator's own backward pass against autograd of the plain expression, both forms."""
    generator = torch.Generator().manual_seed(7 + len(name))
    anchor_labels, bank_labels = CASES[name]
    bank = None if bank_labels is None else unit(len(bank_labels), 6, generator=generator)
    bank_y = None if bank_labels is None else torch.tensor(bank_labels, dtype=torch.long)
    gradients = []
    for loss in (balanced_contrastive, balanced_contrastive_reference):
        anchors = unit(len(anchor_labels), 6, generator=torch.Generator().manual_seed(1)).requires_grad_()
        prototypes = unit(2, 6, generator=torch.Generator().manual_seed(2)).requires_grad_()
        cl, pull = loss(anchors, torch.tensor(anchor_labels), prototypes, bank, bank_y, tau, attraction=True,
                        denominator=denominator)
        (cl + 0.5 * pull).backward()
        gradients.append((cl.item(), anchors.grad, prototypes.grad))
    (cl, anchors, prototypes), (cl_ref, anchors_ref, prototypes_ref) = gradients
    assert cl == pytest.approx(cl_ref, abs=1e-5, rel=1e-6)
    scale = 0.1 / tau  # the gradients grow as 1 / tau
    assert torch.allclose(anchors, anchors_ref, atol=1e-5 * scale, rtol=1e-5)
    assert torch.allclose(prototypes, prototypes_ref, atol=1e-5 * scale, rtol=1e-5)


def test_bf16_similarities_stay_close_to_fp32() -> None:
    generator = torch.Generator().manual_seed(11)
    anchors, prototypes = unit(300, 32, generator=generator), unit(2, 32, generator=generator)
    labels = (torch.rand(300, generator=generator) < 0.1).long()
    gradients = []
    for bf16 in (False, True):
        leaf = anchors.clone().requires_grad_()
        loss, _ = balanced_contrastive(leaf, labels, prototypes, bf16=bf16)
        loss.backward()
        gradients.append((loss.item(), leaf.grad))
    (exact, exact_grad), (fast, fast_grad) = gradients
    assert fast == pytest.approx(exact, rel=1e-3)
    assert fast_grad.dtype == torch.float32
    assert F.cosine_similarity(fast_grad.flatten(), exact_grad.flatten(), dim=0) > 0.999


def test_the_two_denominators_differ_by_the_anchor_term() -> None:
    """Same inputs, different forms: the printed one adds exp(1/tau) / n_y to every denominator."""
    generator = torch.Generator().manual_seed(5)
    anchors, prototypes = unit(6, 4, generator=generator), unit(2, 4, generator=generator)
    labels = torch.tensor([0, 1, 0, 0, 1, 0])
    printed, _ = balanced_contrastive(anchors, labels, prototypes, denominator="printed")
    bcl, _ = balanced_contrastive(anchors, labels, prototypes, denominator="bcl")
    assert printed.item() > bcl.item()
    with pytest.raises(ValueError, match="denominator"):
        balanced_contrastive(anchors, labels, prototypes, denominator="neither")


def test_contrastive_gradient_reaches_anchors_and_prototypes_not_the_bank() -> None:
    generator = torch.Generator().manual_seed(3)
    anchors = unit(6, 4, generator=generator).requires_grad_()
    prototypes = unit(2, 4, generator=generator).requires_grad_()
    bank = unit(3, 4, generator=generator).requires_grad_()
    cl, pull = balanced_contrastive(anchors, torch.tensor([0, 1, 0, 0, 1, 0]), prototypes, bank,
                                    torch.tensor([1, 1, 0]), TAU, attraction=True)
    (cl + pull).backward()
    assert anchors.grad.abs().sum() > 0 and prototypes.grad.abs().sum() > 0
    assert bank.grad is None


def test_contrastive_with_no_anchors_is_a_zero_that_keeps_the_graph() -> None:
    prototypes = torch.randn(2, 4, requires_grad=True)
    cl, pull = balanced_contrastive(torch.zeros(0, 4), torch.zeros(0, dtype=torch.long), prototypes)
    assert cl.item() == 0.0 and pull.item() == 0.0
    cl.backward()
    assert prototypes.grad is not None and torch.all(prototypes.grad == 0)


def test_contrastive_is_finite_for_identical_features() -> None:
    anchors = F.normalize(torch.ones(50, 8), dim=1)
    cl, pull = balanced_contrastive(anchors, torch.arange(50) % 2, anchors[:2], temperature=0.01, attraction=True)
    assert math.isfinite(cl.item()) and math.isfinite(pull.item())


def test_logit_compensated_cross_entropy_matches_eq_4() -> None:
    generator = torch.Generator().manual_seed(1)
    logits = torch.randn(7, 2, generator=generator)
    labels = torch.tensor([0, 1, 0, 0, 1, 0, 0])
    q = [0.9, 0.1]
    log_q = torch.tensor(q).log()
    expected = 0.0
    for row, label in zip(logits.double().tolist(), labels.tolist()):
        adjusted = [row[k] + math.log(q[k]) for k in range(2)]
        expected += -math.log(math.exp(adjusted[label]) / sum(math.exp(a) for a in adjusted))
    assert logit_compensated_ce(logits, labels, log_q).item() == pytest.approx(expected / 7, abs=1e-5)
    assert logit_compensated_ce(torch.zeros(0, 2), torch.zeros(0, dtype=torch.long), log_q).item() == 0.0


def test_weighted_cells_scale_their_own_terms_of_the_mean() -> None:
    generator = torch.Generator().manual_seed(2)
    logits = torch.randn(5, 2, generator=generator)
    labels = torch.tensor([1, 0, 0, 1, 0])
    log_q = torch.tensor([0.8, 0.2]).log()
    each = torch.stack([logit_compensated_ce(logits[k:k + 1], labels[k:k + 1], log_q) for k in range(5)])
    assert logit_compensated_ce(logits, labels, log_q, torch.ones(5)).item() == pytest.approx(
        logit_compensated_ce(logits, labels, log_q).item(), abs=1e-6)
    weight = torch.tensor([3.0, 1.0, 1.0, 1.0, 1.0])
    assert logit_compensated_ce(logits, labels, log_q, weight).item() == pytest.approx(
        float((each * weight).sum() / 5), abs=1e-6)


def test_regression_loss_matches_eq_5() -> None:
    generator = torch.Generator().manual_seed(2)
    predicted, target = torch.rand(5, 4, generator=generator), torch.rand(5, 4, generator=generator)
    expected = sum(sum((p - t) ** 2 for p, t in zip(pr, tr)) for pr, tr in zip(predicted.tolist(), target.tolist()))
    assert regression_loss(predicted, target).item() == pytest.approx(expected / 5, abs=1e-5)
    assert regression_loss(torch.zeros(0, 4), torch.zeros(0, 4)).item() == 0.0
