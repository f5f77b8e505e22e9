"""MAC and parameter counting with forward hooks."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from labcl_ros.harness.flops import count_cost, layer_macs
from labcl_ros.model.network import TRAINING_ONLY_PREFIXES, InferenceNet, LaBCLNet


def test_conv_macs_of_a_known_layer():
    conv = nn.Conv2d(3, 8, 3, padding=1, bias=False)
    cost = count_cost(conv, torch.zeros(1, 3, 10, 10))
    assert cost.macs == 8 * 10 * 10 * 3 * 3 * 3  # outputs x inputs per output
    assert cost.flops == 2 * cost.macs
    assert cost.parameters == 8 * 3 * 3 * 3


def test_grouped_strided_conv_and_linear_per_image():
    conv = nn.Conv2d(4, 8, 3, stride=2, padding=1, groups=2)
    assert layer_macs(conv, torch.zeros(1, 8, 5, 5)) == 8 * 5 * 5 * 2 * 9
    net = nn.Sequential(nn.Flatten(), nn.Linear(12, 5), nn.ReLU(), nn.Linear(5, 2))
    cost = count_cost(net, torch.zeros(4, 3, 2, 2))  # batch of 4, counted per image
    assert cost.macs == 12 * 5 + 5 * 2
    assert cost.parameters == 12 * 5 + 5 + 5 * 2 + 2


def test_layers_that_do_not_run_are_left_out(tiny_model_config):
    net = LaBCLNet(tiny_model_config).eval()
    cost = count_cost(InferenceNet(net), torch.zeros(1, 3, 128, 128, dtype=torch.uint8))
    inference = sum(p.numel() for name, p in net.named_parameters() if not name.startswith(TRAINING_ONLY_PREFIXES))
    assert cost.parameters == inference < sum(p.numel() for p in net.parameters())
    # The stem alone: a 7x7 stride-2 conv from 3 to 24 channels on 64 x 64 outputs.
    stem = 24 * 64 * 64 * 3 * 49
    assert cost.macs > stem


def test_unknown_layers_have_no_mac_count():
    with pytest.raises(TypeError):
        layer_macs(nn.ReLU(), torch.zeros(1))
