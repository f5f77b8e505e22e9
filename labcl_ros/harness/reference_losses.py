"""The balanced contrastive loss as the plain autograd expression the trainer used before the fast
path: one (N, N + M + K) similarity matrix with a weight per column, the anchor's own column
masked, log-sum-exp, and autograd for the backward pass.

It computes exactly what `labcl_ros.training.losses.balanced_contrastive` computes (both
denominator forms, the attraction term) and serves two purposes: the gradient oracle of the tests
for the hand-written backward pass, and the cost of today's fp32 step in `labcl_bench --train`.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from labcl_ros.training.losses import DENOMINATORS, _zero


def balanced_contrastive_reference(anchors: torch.Tensor, labels: torch.Tensor, prototypes: torch.Tensor,
                                   bank: torch.Tensor | None = None, bank_labels: torch.Tensor | None = None,
                                   temperature: float = 0.1, attraction: bool = False, denominator: str = "bcl",
                                   bf16: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Same signature and result as `balanced_contrastive`; `bf16` is accepted and ignored (fp32)."""
    if denominator not in DENOMINATORS:
        raise ValueError(f"denominator must be one of {DENOMINATORS}, got '{denominator}'")
    num_classes = prototypes.shape[0]
    if len(anchors) == 0:
        return _zero(anchors, prototypes), _zero(anchors, prototypes)
    z = anchors.float()
    if bank is None or len(bank) == 0:
        bank = z.new_zeros((0, z.shape[1]))
        bank_labels = labels.new_zeros(0)
    contrast = torch.cat([z, bank.float().detach(), prototypes.float()])
    contrast_labels = torch.cat([labels, bank_labels.to(labels), torch.arange(num_classes, device=z.device)])
    n = len(z)
    class_size = torch.bincount(contrast_labels, minlength=num_classes).float()
    weight = class_size[contrast_labels][None, :].expand(n, -1)
    self_index = torch.arange(n, device=z.device)
    similarity = (z / temperature) @ contrast.T
    if denominator == "bcl":
        own = contrast_labels[None, :] == labels[:, None]
        weight = torch.where(own, weight - 1.0, weight)
        similarity = similarity.index_put((self_index, self_index), z.new_tensor(float("-inf")))
    log_denominator = torch.logsumexp(similarity - weight.log(), dim=1)

    one_hot = F.one_hot(contrast_labels, num_classes).float()
    class_sums = one_hot.T @ contrast
    self_similarity = (z * z).sum(1)
    num_positives = class_size[labels] - 1.0
    positive_similarity = ((z * class_sums[labels]).sum(1) - self_similarity) / num_positives
    contrastive = (log_denominator - positive_similarity / temperature).mean()
    if not attraction:
        return contrastive, _zero(z)
    quadratic = torch.stack([((z @ ((contrast.T * one_hot[:, k]) @ contrast)) * z).sum(1)
                             for k in range(num_classes)], dim=1)
    squares = quadratic.gather(1, labels[:, None]).squeeze(1) - self_similarity ** 2
    pull = (squares - 2.0 * positive_similarity * num_positives + num_positives) / num_positives
    return contrastive, pull.mean()
