"""The LaB-CL network: a backbone, 1x1 heads on its G x G map, and the training-only parts.

Inference runs backbone, neck and the three heads. The projectors and the prototype makers
(the paper's Proj and the MLP that turns classifier weights w_k into prototypes z_ck) are
built by the same class but only run when `forward(..., contrastive=True)`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from labcl_ros.model.backbones import build_backbone, load_torchvision_weights

# Channel order of `LaBCLNet.predict`: the packed map that decoding reads.
PRED_SCORE, PRED_SHAPE, PRED_X, PRED_Y, PRED_COS, PRED_SIN = range(6)
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass
class ModelConfig:
    backbone: str = "resnet50"
    input_size: int = 512
    output_stride: int = 32
    # Channels of the local feature map f_i that heads and projectors read.
    feature_channels: int = 512
    projector_hidden: int = 2048
    projector_out: int = 512
    prototype_hidden: int = 2048

    @property
    def grid_size(self) -> int:
        return self.input_size // self.output_stride

    def validate(self) -> None:
        for name in ("input_size", "output_stride", "feature_channels", "projector_hidden", "projector_out",
                     "prototype_hidden"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.input_size % self.output_stride:
            raise ValueError(f"input_size {self.input_size} is not a multiple of output_stride {self.output_stride}")


def _projector(cin: int, hidden: int, out: int) -> nn.Sequential:
    """Three-layer MLP over each cell, written as 1x1 convolutions."""
    return nn.Sequential(
        nn.Conv2d(cin, hidden, 1, bias=False), nn.BatchNorm2d(hidden), nn.ReLU(inplace=True),
        nn.Conv2d(hidden, hidden, 1, bias=False), nn.BatchNorm2d(hidden), nn.ReLU(inplace=True),
        nn.Conv2d(hidden, out, 1),
    )


def _prototype_maker(cin: int, hidden: int, out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(cin, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, out))


class LaBCLNet(nn.Module):
    def __init__(self, config: ModelConfig, backbone_weights: str | None = None) -> None:
        super().__init__()
        config.validate()
        self.config = config
        self.backbone = build_backbone(config.backbone, config.output_stride)
        if backbone_weights:
            load_torchvision_weights(self.backbone, backbone_weights)
        c = config.feature_channels
        self.neck = nn.Sequential(
            nn.Conv2d(self.backbone.out_channels, c, 3, padding=1, bias=False),
            nn.BatchNorm2d(c), nn.ReLU(inplace=True),
        )
        self.cls_id = nn.Conv2d(c, 2, 1)  # background (0) vs junction (1)
        self.cls_sh = nn.Conv2d(c, 2, 1)  # T (0) vs L (1)
        self.reg = nn.Conv2d(c, 4, 1)  # x, y offset in the cell; cos, sin of the direction
        self.proj_id = _projector(c, config.projector_hidden, config.projector_out)
        self.proj_sh = _projector(c, config.projector_hidden, config.projector_out)
        self.proto_id = _prototype_maker(c, config.prototype_hidden, config.projector_out)
        self.proto_sh = _prototype_maker(c, config.prototype_hidden, config.projector_out)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1) * 255.0, persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1) * 255.0, persistent=False)

    def features(self, images: torch.Tensor) -> torch.Tensor:
        """Local features f_i (B, C, G, G) from RGB images scaled 0..255 (uint8 or float)."""
        x = (images.float() - self.mean) / self.std
        return self.neck(self.backbone(x))

    def heads(self, features: torch.Tensor) -> dict[str, torch.Tensor]:
        reg = self.reg(features)
        return {
            "id_logits": self.cls_id(features),
            "sh_logits": self.cls_sh(features),
            "offset": torch.sigmoid(reg[:, :2]),
            "direction": torch.tanh(reg[:, 2:]),
        }

    def contrastive(self, features: torch.Tensor) -> dict[str, torch.Tensor]:
        """Normalised projections z_i and prototypes z_ck (made from the classifier weights)."""
        w_id = self.cls_id.weight.flatten(1)  # (2, C): w_k of each class
        w_sh = self.cls_sh.weight.flatten(1)
        return {
            "z_id": F.normalize(self.proj_id(features), dim=1),
            "z_sh": F.normalize(self.proj_sh(features), dim=1),
            "proto_id": F.normalize(self.proto_id(w_id), dim=1),
            "proto_sh": F.normalize(self.proto_sh(w_sh), dim=1),
        }

    def forward(self, images: torch.Tensor, contrastive: bool = False) -> dict[str, torch.Tensor]:
        features = self.features(images)
        out = self.heads(features)
        if contrastive:
            out.update(self.contrastive(features))
        return out

    def predict(self, images: torch.Tensor) -> torch.Tensor:
        """Packed inference map (B, 6, G, G): junction prob, L prob, x, y, cos, sin."""
        out = self.heads(self.features(images))
        score = torch.softmax(out["id_logits"], dim=1)[:, 1:2]
        shape = torch.softmax(out["sh_logits"], dim=1)[:, 1:2]
        return torch.cat([score, shape, out["offset"], out["direction"]], dim=1)


class InferenceNet(nn.Module):
    """`LaBCLNet.predict` as a module's forward, for export and compiled backends."""

    def __init__(self, net: LaBCLNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.net.predict(images)


TRAINING_ONLY_PREFIXES = ("proj_id.", "proj_sh.", "proto_id.", "proto_sh.")
