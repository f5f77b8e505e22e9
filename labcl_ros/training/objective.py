"""The full LaB-CL objective of one minibatch: which cells feed which loss, the banks, the weights.

View 1 (the first B images of the batch) feeds the detection losses L_LC_sh, L_LC_id and L_Reg;
views 2 and 3 feed the contrastive branch: L_CL_sh over their junction cells with a known shape, L_CL_id and L_A_id
over all their cells (or all junction cells and sampled background cells), with the banks M_J and
M_B. Under DDP the contrastive features of all ranks are gathered first.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from labcl_ros.training.banks import MemoryBank, hard_negatives
from labcl_ros.training.config import LossConfig
from labcl_ros.training.distributed import DistContext, gather_with_grad
from labcl_ros.training.losses import balanced_contrastive, logit_compensated_ce, regression_loss

LOSS_NAMES = ("cl_sh", "cl_id", "a_id", "lc_sh", "lc_id", "reg")
BACKGROUND, JUNCTION = 0, 1


def _cells(tensor: torch.Tensor) -> torch.Tensor:
    """(N, C, G, G) -> (N * G * G, C), cell order n, row, column."""
    return tensor.permute(0, 2, 3, 1).reshape(-1, tensor.shape[1])


@dataclass
class LossResult:
    total: torch.Tensor  # what to back-propagate
    parts: dict[str, float]  # each unweighted loss, for logging


class Objective:
    def __init__(self, config: LossConfig, class_frequencies: dict[str, list[float]], dim: int,
                 device: torch.device, context: DistContext | None = None, bf16: bool = False) -> None:
        self.config = config
        self.bf16 = bf16  # the fast path: contrastive similarities from bfloat16 inputs
        # Swappable for the plain autograd form, which `labcl_bench --train` times as today's step.
        self.contrastive_loss = balanced_contrastive
        self.context = context or DistContext()
        self.log_q_id = torch.tensor(class_frequencies["id"], device=device).log()
        self.log_q_sh = torch.tensor(class_frequencies["shape"], device=device).log()
        self.bank_junction = MemoryBank(config.bank_size, dim, device)  # M_J
        self.bank_hard = MemoryBank(config.bank_size, dim, device)  # M_B

    @property
    def views(self) -> int:
        return 3 if self.config.contrastive else 1

    def __call__(self, out: dict[str, torch.Tensor], targets: dict[str, torch.Tensor], batch_size: int,
                 generator: torch.Generator | None = None) -> LossResult:
        """`out` from `LaBCLNet.forward` on the views stacked view-major (V * B images);
        `targets` the matching grid targets with the same leading V * B."""
        b = batch_size
        losses = self.detection(out, targets, b)
        if self.config.contrastive:
            losses.update(self.contrastive(out, targets, b, generator))
        weights = self.config.weights
        # Contrastive terms are computed on every rank over all ranks' features: scaling them by
        # the world size makes DDP's gradient average the gradient of the global loss.
        scale = {name: (self.context.world_size if name in ("cl_sh", "cl_id", "a_id") else 1) for name in losses}
        total = sum(getattr(weights, name) * scale[name] * value for name, value in losses.items())
        return LossResult(total, {name: float(value.detach()) for name, value in losses.items()})

    def detection(self, out: dict[str, torch.Tensor], targets: dict[str, torch.Tensor], b: int
                  ) -> dict[str, torch.Tensor]:
        """Every labelled cell teaches junction vs background and every junction cell its offset;
        shape and direction only where the label gives them (position-only labels mask them out);
        faint junction cells weigh `faint_paint_weight` in L_LC_id."""
        is_junction = targets["junction"][:b].reshape(-1) > 0
        labelled = targets["labelled"][:b].reshape(-1) > 0
        shape_known = is_junction & (targets["shape_known"][:b].reshape(-1) > 0)
        direction_known = is_junction & (targets["direction_known"][:b].reshape(-1) > 0)
        id_logits = _cells(out["id_logits"][:b])
        sh_logits = _cells(out["sh_logits"][:b])[shape_known]
        offset, direction = _cells(out["offset"][:b]), _cells(out["direction"][:b])
        return {
            "lc_sh": logit_compensated_ce(sh_logits, targets["shape"][:b].reshape(-1)[shape_known], self.log_q_sh),
            "lc_id": logit_compensated_ce(id_logits[labelled], is_junction[labelled].long(), self.log_q_id,
                                          targets["weight"][:b].reshape(-1)[labelled]),
            # Eq. 5 as two means, over the junction cells and over those with a direction: the same
            # as eq. 5 where every label has a direction.
            "reg": (regression_loss(offset[is_junction], _cells(targets["offset"][:b])[is_junction])
                    + regression_loss(direction[direction_known], _cells(targets["direction"][:b])[direction_known])),
        }

    def contrastive(self, out: dict[str, torch.Tensor], targets: dict[str, torch.Tensor], b: int,
                    generator: torch.Generator | None) -> dict[str, torch.Tensor]:
        config, context = self.config, self.context
        z_id = gather_with_grad(_cells(out["z_id"][b:]), context)
        z_sh = gather_with_grad(_cells(out["z_sh"][b:]), context)
        labels = gather_with_grad(targets["junction"][b:].reshape(-1).long(), context)
        shapes = gather_with_grad(targets["shape"][b:].reshape(-1), context)
        shape_known = gather_with_grad(targets["shape_known"][b:].reshape(-1), context) > 0
        labelled = gather_with_grad(targets["labelled"][b:].reshape(-1), context) > 0
        probability = torch.softmax(_cells(out["id_logits"][b:]).detach().float(), dim=1)[:, JUNCTION]
        probability = gather_with_grad(probability, context)
        is_junction = labels == JUNCTION
        is_background = labelled & ~is_junction  # a cell in the unlabelled band is neither

        anchors = torch.nonzero(labelled).flatten()
        if config.background_anchors is not None:
            background = torch.nonzero(is_background).flatten()
            if len(background) > config.background_anchors:
                pick = torch.randperm(len(background), generator=generator)[: config.background_anchors]
                background = background[pick.to(background.device)]
            anchors = torch.cat([torch.nonzero(is_junction).flatten(), background.sort().values])

        banked = [self.bank_junction.entries()]
        bank_labels = [torch.full((len(banked[0]),), JUNCTION, device=labels.device)]
        if config.hard_negatives:
            banked.append(self.bank_hard.entries())
            bank_labels.append(torch.full((len(banked[1]),), BACKGROUND, device=labels.device))
        cl_id, a_id = self.contrastive_loss(z_id[anchors], labels[anchors], out["proto_id"], torch.cat(banked),
                                           torch.cat(bank_labels), config.temperature, config.further_attraction,
                                           config.denominator, self.bf16)
        # The shape space contrasts only the junction cells whose label gives the shape.
        with_shape = is_junction & shape_known
        cl_sh, _ = self.contrastive_loss(z_sh[with_shape], shapes[with_shape], out["proto_sh"],
                                        temperature=config.temperature, denominator=config.denominator,
                                        bf16=self.bf16)

        self.bank_junction.push(z_id[is_junction])
        if config.hard_negatives:
            self.bank_hard.push(hard_negatives(z_id.detach(), probability, is_background,
                                               config.hard_negative_fraction))
        losses = {"cl_sh": cl_sh, "cl_id": cl_id}
        if config.further_attraction:
            losses["a_id"] = a_id
        return losses

    def state_dict(self) -> dict:
        return {"junction": self.bank_junction.state_dict(), "hard": self.bank_hard.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.bank_junction.load_state_dict(state["junction"])
        self.bank_hard.load_state_dict(state["hard"])
