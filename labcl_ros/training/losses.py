"""The LaB-CL losses (eq. 1-5 of the paper), in float32 with log-sum-exp (the fast path takes the
contrastive similarity matmuls from bfloat16 inputs).

Notation: z_i the normalised projection of anchor cell i, y_i its class, A_k the anchors of class
k in the minibatch, M_k the memory bank of class k (empty in the shape space), c_k the prototype
of class k and tau the temperature. The contrast set of anchor i is every anchor, every bank
entry and both prototypes; its positives P(i) are the members of class y_i among them except i,
so |P(i)| = |A_y| + |M_y|. With n_k = |A_k| + |M_k| + 1 (each class's size, prototype included):

    L_CL  = mean_i  -1/|P(i)| sum_{p in P(i)} log( exp(z_i.z_p/tau) / D_i )                 (1, 2)
    L_A   = mean_i  1/(|A_y| + |M_y|) sum_{p in P(i)} (z_i.z_p - 1)^2                          (3)
    L_LC  = mean_i  -log softmax(logits_i + log q)_{y_i}                                      (4)
    L_Reg = 1/|J| sum_{i in J} (x_i - x^_i)^2 + (y_i - y^_i)^2 + (cos_i - cos^_i)^2 + (sin_i - sin^_i)^2   (5)

The denominator D_i comes in two forms (`denominator`):
- "printed", eq. 1 and 2 as the paper prints them: the anchor stays in its own class's term,
      D_i = sum_k 1/n_k sum_{j in A_k u M_k u {c_k}} exp(z_i.z_j/tau);
- "bcl", BCL's reference code: the anchor leaves its own class's sum and count,
      D_i = sum_k 1/(n_k - [k = y_i]) sum_{j in A_k u M_k u {c_k}, j != i} exp(z_i.z_j/tau).
The printed self term is the constant exp(1/tau) / n_y: it teaches nothing and, at tau = 0.1,
outweighs the rest of a small class's term, shrinking that class's gradient.

A class missing from the minibatch still has its prototype (and bank), so every |P(i)| >= 1.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

DENOMINATORS = ("printed", "bcl")


def _zero(*tensors: torch.Tensor) -> torch.Tensor:
    """A zero that still touches `tensors`, so every parameter gets a (zero) gradient under DDP."""
    return sum(t.float().sum() * 0.0 for t in tensors)


def balanced_contrastive(anchors: torch.Tensor, labels: torch.Tensor, prototypes: torch.Tensor,
                         bank: torch.Tensor | None = None, bank_labels: torch.Tensor | None = None,
                         temperature: float = 0.1, attraction: bool = False, denominator: str = "bcl",
                         bf16: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Balanced supervised contrastive loss (eq. 1, or eq. 2 with a bank) and the further
    attraction (eq. 3, zero unless `attraction`). anchors (N, D), labels (N,) in [0, K),
    prototypes (K, D) for classes 0..K-1, bank (M, D) with bank_labels (M,).

    Only the denominator needs the N x (N + M + K) similarities; the sums over positives are
    taken through per-class sums and second moments of the contrast set, minus the anchor itself.
    `bf16` computes those similarities (and their two gradient products) from bfloat16 inputs:
    the training fast path; everything else stays float32."""
    if denominator not in DENOMINATORS:
        raise ValueError(f"denominator must be one of {DENOMINATORS}, got '{denominator}'")
    num_classes = prototypes.shape[0]
    if len(anchors) == 0:
        return _zero(anchors, prototypes), _zero(anchors, prototypes)
    # The loss is a mean over anchors, so they may be taken grouped by class; the contrast set is
    # laid out class by class (anchors, bank, prototype), so each class's term is one column block
    # and no N x (N + M + K) weight or mask tensor is ever built.
    labels, order = torch.sort(labels, stable=True)
    z = anchors.float()[order]
    if bank is None or len(bank) == 0:
        bank = z.new_zeros((0, z.shape[1]))
        bank_labels = labels.new_zeros(0)
    bank = bank.float().detach()
    bank_labels = bank_labels.to(labels)
    classes = torch.arange(num_classes, device=z.device)
    anchor_count = torch.bincount(labels, minlength=num_classes)
    bank_count = torch.bincount(bank_labels, minlength=num_classes)
    blocks = [torch.cat([z[labels == k], bank[bank_labels == k], prototypes[k:k + 1].float()])
              for k in range(num_classes)]
    contrast = torch.cat(blocks)
    class_size = (anchor_count + bank_count + 1).float()  # n_k = |A_k| + |M_k| + 1
    block_end = torch.cumsum(class_size.long(), 0)
    block_start = block_end - class_size.long()
    n = len(z)
    log_weight = class_size.log().expand(n, num_classes)
    self_columns = None
    if denominator == "bcl":
        # Anchor i is the r-th anchor of its class: column block_start[y_i] + r.
        rank = torch.arange(n, device=z.device) - (torch.cumsum(anchor_count, 0) - anchor_count)[labels]
        self_columns = block_start[labels] + rank
        # Own class: 1 / (n_y - 1); n_y >= 2 because the anchor and the prototype are both in it.
        own = labels[:, None] == classes[None, :]
        log_weight = torch.where(own, (class_size - 1.0).log().expand(n, num_classes), log_weight)
    blocks_at = [(int(start), int(end)) for start, end in zip(block_start, block_end)]
    log_denominator = _LogDenominator.apply(z / temperature, contrast, log_weight.contiguous(), blocks_at,
                                            self_columns, bf16)

    class_sums = torch.stack([block.sum(0) for block in blocks])  # (K, D)
    self_similarity = (z * z).sum(1)
    num_positives = class_size[labels] - 1.0  # |A_y| + |M_y| >= 1 thanks to the prototype
    positive_similarity = ((z * class_sums[labels]).sum(1) - self_similarity) / num_positives
    contrastive = (log_denominator - positive_similarity / temperature).mean()
    if not attraction:
        return contrastive, _zero(z)
    # sum_p (z_i.z_p - 1)^2 = z_i^T C_y z_i - (z_i.z_i)^2 - 2 sum_p z_i.z_p + |P(i)|, C_k = sum_{j in k} z_j z_j^T.
    quadratic = torch.stack([((z @ (block.T @ block)) * z).sum(1) for block in blocks], dim=1)  # (N, K)
    squares = quadratic.gather(1, labels[:, None]).squeeze(1) - self_similarity ** 2
    pull = (squares - 2.0 * positive_similarity * num_positives + num_positives) / num_positives
    return contrastive, pull.mean()


# The shift below keeps exp(a_i.c_j - shift_i) within [exp(-2 shift_i), 1]; beyond this shift
# (unit vectors at a temperature under 0.025) the smallest terms would leave float32's normal
# range, and the denominator takes the log-sum-exp route with its row maxima instead.
_SHIFT_LIMIT = 40.0


class _LogDenominator(torch.autograd.Function):
    """log D_i = log sum_k exp(-w_{i,k}) sum_{j in k} exp(a_i.c_j) over the contrast columns j,
    the anchor's own column left out when given; class k's columns are the block [start_k, end_k).

    Written as one function so the (N, N + M + K) matrix is made once, exponentiated in place and,
    in the backward pass, scaled in place into the softmax that both gradients need: autograd of
    the same expression would allocate and fill several matrices of that size. The rows are
    shifted by the Cauchy-Schwarz bound |a_i| max_j |c_j| >= a_i.c_j, not by their maxima, which
    would cost a pass over the matrix: the features are unit vectors, so the bound is 1 / tau.
    The class weights scale each block's row sums (N x K numbers), not the matrix."""

    @staticmethod
    def forward(ctx, a: torch.Tensor, c: torch.Tensor, log_weight: torch.Tensor, blocks: list[tuple[int, int]],
                self_columns: torch.Tensor | None, bf16: bool) -> torch.Tensor:
        ctx.bf16 = bf16
        shift = a.norm(dim=1) * c.norm(dim=1).max()
        scores = _matmul(a, c.T, bf16)
        rows = torch.arange(len(a), device=a.device)
        if float(shift.max()) > _SHIFT_LIMIT:
            for k, (start, end) in enumerate(blocks):
                scores[:, start:end] -= log_weight[:, k:k + 1]
            if self_columns is not None:
                scores[rows, self_columns] = float("-inf")
            result = torch.logsumexp(scores, dim=1)
            ctx.save_for_backward(a, c, scores, result)
            ctx.shifted = False
            return result
        exp = scores.sub_(shift[:, None]).exp_()
        if self_columns is not None:
            exp[rows, self_columns] = 0.0
        block_sums = torch.stack([exp[:, start:end].sum(1) for start, end in blocks], dim=1)  # (N, K)
        class_weight = (-log_weight).exp()
        denominator = (block_sums * class_weight).sum(1)  # D_i exp(-shift_i)
        ctx.save_for_backward(a, c, exp, class_weight / denominator[:, None])
        ctx.shifted, ctx.blocks = True, blocks
        return denominator.log() + shift

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        if not ctx.shifted:
            a, c, scores, result = ctx.saved_tensors
            weights = scores.sub_(result[:, None]).exp_().mul_(grad[:, None])  # d log D_i / d s_ij, times grad
        else:
            a, c, weights, block_scale = ctx.saved_tensors
            block_scale = block_scale * grad[:, None]  # d log D_i / d s_ij = exp_ij w_{i,k(j)} / D_i, times grad
            for k, (start, end) in enumerate(ctx.blocks):
                weights[:, start:end].mul_(block_scale[:, k:k + 1])
        if ctx.bf16:
            # One bfloat16 copy for both products (a mixed-type multiply writing it would be 2x slower).
            weights, a, c = weights.bfloat16(), a.bfloat16(), c.bfloat16()
            return (weights @ c).float(), (weights.T @ a).float(), None, None, None, None
        return weights @ c, weights.T @ a, None, None, None, None


def _matmul(a: torch.Tensor, b: torch.Tensor, bf16: bool) -> torch.Tensor:
    """a @ b in float32, or from bfloat16 inputs (fp32 accumulation on AMX and tensor cores)."""
    if not bf16:
        return a @ b
    return (a.bfloat16() @ b.bfloat16()).float()


def logit_compensated_ce(logits: torch.Tensor, labels: torch.Tensor, log_prior: torch.Tensor,
                         weight: torch.Tensor | None = None) -> torch.Tensor:
    """Cross entropy of (N, K) logits plus log q_k (eq. 4); zero for no cells. `weight` (N,)
    scales each cell's term of the mean (all ones: eq. 4 itself)."""
    if len(logits) == 0:
        return _zero(logits)
    compensated = logits.float() + log_prior.to(logits.device).float()
    if weight is None:
        return F.cross_entropy(compensated, labels)
    return (F.cross_entropy(compensated, labels, reduction="none") * weight.float()).mean()


def regression_loss(predicted: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Sum of squared errors of (x, y, cos, sin), averaged over the junction cells (eq. 5)."""
    if len(predicted) == 0:
        return _zero(predicted)
    return ((predicted.float() - target.float()) ** 2).sum(1).mean()
