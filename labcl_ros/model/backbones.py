"""ResNet backbones in plain torch, module for module as torchvision builds them.

The attribute names (conv1, bn1, layer1..layer4, downsample.0/1) match torchvision, so a
torchvision ImageNet checkpoint saved to a file loads with `load_torchvision_weights`.
The classifier (avgpool, fc) is left out: we need the feature map only.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn


def conv3x3(in_planes: int, out_planes: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(in_planes, out_planes, 3, stride=stride, padding=1, bias=False)


def conv1x1(in_planes: int, out_planes: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(in_planes, out_planes, 1, stride=stride, bias=False)


class BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, inplanes: int, planes: int, stride: int = 1,
                 downsample: nn.Module | None = None) -> None:
        super().__init__()
        self.conv1 = conv3x3(inplanes, planes, stride)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = conv3x3(planes, planes)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class Bottleneck(nn.Module):
    expansion = 4

    def __init__(self, inplanes: int, planes: int, stride: int = 1,
                 downsample: nn.Module | None = None) -> None:
        super().__init__()
        self.conv1 = conv1x1(inplanes, planes)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = conv3x3(planes, planes, stride)  # stride on the 3x3, as torchvision v1.5
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = conv1x1(planes, planes * self.expansion)
        self.bn3 = nn.BatchNorm2d(planes * self.expansion)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + identity)


class ResNet(nn.Module):
    """ResNet trunk; `last_stride` 1 keeps layer4 at stride 16 instead of 32."""

    def __init__(self, block: type[BasicBlock] | type[Bottleneck], layers: list[int],
                 widths: tuple[int, int, int, int] = (64, 128, 256, 512), last_stride: int = 2) -> None:
        super().__init__()
        self.inplanes = widths[0]
        self.conv1 = nn.Conv2d(3, self.inplanes, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(self.inplanes)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
        self.layer1 = self._make_layer(block, widths[0], layers[0])
        self.layer2 = self._make_layer(block, widths[1], layers[1], stride=2)
        self.layer3 = self._make_layer(block, widths[2], layers[2], stride=2)
        self.layer4 = self._make_layer(block, widths[3], layers[3], stride=last_stride)
        self.out_channels = widths[3] * block.expansion
        self.stride = 16 * last_stride
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def _make_layer(self, block: type[BasicBlock] | type[Bottleneck], planes: int, blocks: int,
                    stride: int = 1) -> nn.Sequential:
        downsample = None
        if stride != 1 or self.inplanes != planes * block.expansion:
            downsample = nn.Sequential(
                conv1x1(self.inplanes, planes * block.expansion, stride),
                nn.BatchNorm2d(planes * block.expansion),
            )
        layers = [block(self.inplanes, planes, stride, downsample)]
        self.inplanes = planes * block.expansion
        layers += [block(self.inplanes, planes) for _ in range(1, blocks)]
        return nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))

    def scale_residuals(self, blocks: list[str], scale: float = 0.0) -> None:
        """Set the last batch norm of each named block (such as "layer3.1") to scale `scale`, shift
        0. At 0 its residual branch adds 0 and, its input being a ReLU's output already, the block
        passes it on unchanged; a small scale starts it near that, already in use."""
        for name in blocks:
            block = self.get_submodule(name)
            last_norm = block.bn3 if isinstance(block, Bottleneck) else block.bn2
            nn.init.constant_(last_norm.weight, scale)
            nn.init.zeros_(last_norm.bias)


# name: (block, layers, widths). "light" is our CPU backbone: a ResNet-10 at quarter width;
# "light12" adds a second layer3 block (16 % more FLOPs at stride 16), grown from "light" by --init.
BACKBONES: dict[str, tuple[type[BasicBlock] | type[Bottleneck], list[int], tuple[int, int, int, int]]] = {
    "resnet18": (BasicBlock, [2, 2, 2, 2], (64, 128, 256, 512)),
    "resnet34": (BasicBlock, [3, 4, 6, 3], (64, 128, 256, 512)),
    "resnet50": (Bottleneck, [3, 4, 6, 3], (64, 128, 256, 512)),
    "light": (BasicBlock, [1, 1, 1, 1], (24, 48, 96, 160)),
    "light12": (BasicBlock, [1, 1, 2, 1], (24, 48, 96, 160)),
}


def build_backbone(name: str, output_stride: int = 32) -> ResNet:
    if name not in BACKBONES:
        raise ValueError(f"unknown backbone '{name}' (known: {', '.join(BACKBONES)})")
    if output_stride not in (16, 32):
        raise ValueError(f"output_stride must be 16 or 32, got {output_stride}")
    block, layers, widths = BACKBONES[name]
    return ResNet(block, layers, widths, last_stride=output_stride // 16)


def added_blocks(source: str, target: str) -> list[str]:
    """The blocks `target` has beyond `source` ("layer3.1", ...), when `target` is `source` made
    deeper: the same block and widths, no fewer blocks in any layer. ValueError otherwise."""
    for name in (source, target):
        if name not in BACKBONES:
            raise ValueError(f"unknown backbone '{name}' (known: {', '.join(BACKBONES)})")
    (source_block, source_layers, source_widths), (block, layers, widths) = BACKBONES[source], BACKBONES[target]
    if source_block is not block or source_widths != widths or any(a > b for a, b in zip(source_layers, layers)):
        raise ValueError(f"backbone '{target}' is not '{source}' made deeper")
    return [f"layer{layer + 1}.{index}" for layer, (have, want) in enumerate(zip(source_layers, layers))
            for index in range(have, want)]


def load_torchvision_weights(backbone: ResNet, path: str | Path) -> None:
    """Load a torchvision ResNet state dict from a local file (its fc.* keys are ignored)."""
    path = Path(path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # the weights-only unpickler fails on junk in many ways (KeyError, EOFError, ...)
        reason = (str(exc).splitlines() or [type(exc).__name__])[0]
        raise ValueError(f"{path}: cannot load backbone weights ({reason})") from exc
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    if not isinstance(state, dict):
        raise ValueError(f"{path}: not a state dict")
    state = {k: v for k, v in state.items() if not k.startswith("fc.")}
    expected = backbone.state_dict()
    # Older torchvision files have no BatchNorm num_batches_tracked; loading fills those in.
    missing = sorted(k for k in expected.keys() - state.keys() if not k.endswith("num_batches_tracked"))
    unexpected = sorted(state.keys() - expected.keys())
    # load_state_dict raises a bare RuntimeError on a shape mismatch: check it here, by name.
    wrong = sorted(k for k in expected.keys() & state.keys() if tuple(state[k].shape) != tuple(expected[k].shape))
    if missing or unexpected or wrong:
        raise ValueError(f"{path}: backbone keys do not match (missing {missing[:5]}, unexpected {unexpected[:5]}, "
                         f"wrong shape {wrong[:5]})")
    backbone.load_state_dict(state, strict=False)
