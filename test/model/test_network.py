"""LaB-CL network: backbones with torchvision key names, head shapes, grid size, weights loading."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from labcl_ros.model.backbones import added_blocks, build_backbone, load_torchvision_weights
from labcl_ros.model.network import PRED_COS, PRED_SCORE, PRED_SHAPE, PRED_SIN, PRED_X, PRED_Y, InferenceNet, LaBCLNet

torch.set_num_threads(1)

# Counts of torchvision's resnet state dicts without fc.weight and fc.bias.
TORCHVISION_KEYS = {"resnet18": 120, "resnet34": 216, "resnet50": 318}


def small_config(tiny_model_config, backbone: str, input_size: int, stride: int):
    return dataclasses.replace(tiny_model_config, backbone=backbone, input_size=input_size, output_stride=stride)


@pytest.mark.parametrize(("backbone", "input_size", "stride"), [
    ("light", 128, 16), ("light", 128, 32), ("resnet18", 64, 32), ("resnet34", 64, 16), ("resnet50", 64, 32),
])
def test_forward_shapes_and_grid_size(tiny_model_config, backbone: str, input_size: int, stride: int) -> None:
    torch.manual_seed(0)
    config = small_config(tiny_model_config, backbone, input_size, stride)
    model = LaBCLNet(config).eval()
    grid = input_size // stride
    assert config.grid_size == grid
    images = torch.randint(0, 256, (2, 3, input_size, input_size), dtype=torch.uint8)
    with torch.no_grad():
        out = model(images, contrastive=True)
        packed = model.predict(images)
    assert out["id_logits"].shape == (2, 2, grid, grid)
    assert out["sh_logits"].shape == (2, 2, grid, grid)
    assert out["offset"].shape == (2, 2, grid, grid)
    assert out["direction"].shape == (2, 2, grid, grid)
    z_dim = config.projector_out
    assert out["z_id"].shape == (2, z_dim, grid, grid) and out["z_sh"].shape == (2, z_dim, grid, grid)
    assert out["proto_id"].shape == (2, z_dim) and out["proto_sh"].shape == (2, z_dim)
    for key in ("z_id", "z_sh"):
        torch.testing.assert_close(out[key].norm(dim=1), torch.ones(2, grid, grid))
    for key in ("proto_id", "proto_sh"):
        torch.testing.assert_close(out[key].norm(dim=1), torch.ones(2))
    assert packed.shape == (2, 6, grid, grid)
    assert torch.all((packed[:, [PRED_SCORE, PRED_SHAPE, PRED_X, PRED_Y]] >= 0)
                     & (packed[:, [PRED_SCORE, PRED_SHAPE, PRED_X, PRED_Y]] <= 1))
    assert torch.all(packed[:, [PRED_COS, PRED_SIN]].abs() <= 1)
    torch.testing.assert_close(packed[:, PRED_SCORE], torch.softmax(out["id_logits"], 1)[:, 1])
    torch.testing.assert_close(packed[:, PRED_SHAPE], torch.softmax(out["sh_logits"], 1)[:, 1])


def test_inference_forward_skips_training_parts(tiny_model_config) -> None:
    model = LaBCLNet(tiny_model_config).eval()
    images = torch.zeros(1, 3, 128, 128, dtype=torch.uint8)
    assert "z_id" not in model(images)
    with torch.no_grad():
        torch.testing.assert_close(InferenceNet(model)(images), model.predict(images))
    float_images = images.float()
    with torch.no_grad():
        torch.testing.assert_close(model.predict(float_images), model.predict(images))


@pytest.mark.parametrize("name", sorted(TORCHVISION_KEYS))
def test_backbone_state_dict_uses_torchvision_names(name: str) -> None:
    keys = set(build_backbone(name).state_dict())
    assert len(keys) == TORCHVISION_KEYS[name]
    assert {"conv1.weight", "bn1.running_var", "layer4.0.downsample.0.weight", "layer2.0.downsample.1.bias"} <= keys
    assert not any(k.startswith(("fc.", "avgpool")) for k in keys)
    if name == "resnet50":
        assert {"layer1.0.downsample.0.weight", "layer1.0.conv3.weight", "layer4.2.bn3.num_batches_tracked"} <= keys
    else:
        assert "layer1.0.downsample.0.weight" not in keys


def test_backbone_channels_and_stride() -> None:
    assert build_backbone("resnet50").out_channels == 2048
    assert build_backbone("resnet18").out_channels == 512
    assert build_backbone("light", 16).stride == 16
    with pytest.raises(ValueError, match="unknown backbone 'resnet101'"):
        build_backbone("resnet101")
    with pytest.raises(ValueError, match="output_stride must be 16 or 32"):
        build_backbone("light", 8)


def test_a_deeper_backbone_starts_as_the_one_it_grew_from() -> None:
    assert added_blocks("light", "light12") == ["layer3.1"]
    assert added_blocks("resnet18", "resnet34") == ["layer1.2", "layer2.2", "layer2.3", "layer3.2", "layer3.3",
                                                    "layer3.4", "layer3.5", "layer4.2"]
    assert added_blocks("light", "light") == []
    for source, target in (("light12", "light"), ("light", "resnet18"), ("resnet34", "resnet50")):
        with pytest.raises(ValueError, match="is not .* made deeper"):
            added_blocks(source, target)
    torch.manual_seed(0)
    for source_name, target_name in (("light", "light12"), ("resnet18", "resnet34")):
        source, target = build_backbone(source_name, 16), build_backbone(target_name, 16)
        with torch.no_grad():  # batch-norm statistics and affine terms away from their defaults
            for module in source.modules():
                if isinstance(module, torch.nn.BatchNorm2d):
                    module.running_mean.uniform_(-0.5, 0.5)
                    module.running_var.uniform_(0.5, 2.0)
                    module.weight.uniform_(0.5, 1.5)
                    module.bias.uniform_(-0.2, 0.2)
        target.load_state_dict(source.state_dict(), strict=False)
        images = torch.randn(2, 3, 64, 64)
        assert not torch.allclose(target.eval()(images), source.eval()(images))  # grown but not yet identities
        target.scale_residuals(added_blocks(source_name, target_name))
        for mode in (False, True):  # running statistics, then batch statistics
            torch.testing.assert_close(target.train(mode)(images), source.train(mode)(images), rtol=0, atol=0)


def test_input_size_must_be_a_multiple_of_the_stride(tiny_model_config) -> None:
    with pytest.raises(ValueError, match="not a multiple"):
        LaBCLNet(dataclasses.replace(tiny_model_config, input_size=100))


def test_load_torchvision_weights_round_trip(tmp_path, tiny_model_config) -> None:
    torch.manual_seed(1)
    source = build_backbone("resnet18")
    state = dict(source.state_dict())
    state["fc.weight"], state["fc.bias"] = torch.zeros(1000, 512), torch.zeros(1000)  # as torchvision saves it
    path = tmp_path / "resnet18-f37072fd.pth"
    torch.save(state, path)
    target = build_backbone("resnet18")
    load_torchvision_weights(target, path)
    for key, value in source.state_dict().items():
        torch.testing.assert_close(target.state_dict()[key], value)
    # Files saved before BatchNorm counted its batches have no num_batches_tracked keys.
    old_style = tmp_path / "resnet18-5c106cde.pth"
    torch.save({k: v for k, v in state.items() if not k.endswith("num_batches_tracked")}, old_style)
    load_torchvision_weights(target, old_style)
    # A {"state_dict": ...} wrapper and loading through the network config work too.
    wrapped = tmp_path / "wrapped.pth"
    torch.save({"state_dict": state}, wrapped)
    model = LaBCLNet(dataclasses.replace(tiny_model_config, backbone="resnet18", input_size=64, output_stride=32),
                     backbone_weights=str(wrapped))
    torch.testing.assert_close(model.backbone.conv1.weight, source.conv1.weight)


def test_load_torchvision_weights_errors_name_the_file(tmp_path) -> None:
    path = tmp_path / "resnet18.pth"
    torch.save(build_backbone("resnet18").state_dict(), path)
    with pytest.raises(ValueError, match=r"resnet18\.pth: backbone keys do not match"):
        load_torchvision_weights(build_backbone("resnet50"), path)
    with pytest.raises(ValueError, match=r"absent\.pth: cannot load"):
        load_torchvision_weights(build_backbone("resnet18"), tmp_path / "absent.pth")
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"\x00" * 64)
    with pytest.raises(ValueError, match=r"junk\.pth"):
        load_torchvision_weights(build_backbone("resnet18"), junk)
    for content in (b"hello", b""):
        junk.write_bytes(content)
        with pytest.raises(ValueError, match=r"junk\.pth: cannot load"):
            load_torchvision_weights(build_backbone("resnet18"), junk)
    listing = tmp_path / "list.pth"
    torch.save([1, 2], listing)
    with pytest.raises(ValueError, match=r"list\.pth: not a state dict"):
        load_torchvision_weights(build_backbone("resnet18"), listing)
