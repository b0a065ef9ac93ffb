"""Image backbone: output shapes and strides, torchvision layout, frozen stages / batch norms, state-dict loading."""
import dataclasses

import pytest
import torch
from torch import nn

from genad_model.backbone import FrozenBatchNorm2d, ImageBackbone
from genad_model.config import BackboneConfig

# Parameter counts of torchvision resnet18/34/50 (11 689 512 / 21 797 672 / 25 557 032) minus the ImageNet fc
# layer (512·1000 + 1000 for 18/34, 2048·1000 + 1000 for 50).
TORCHVISION_PARAMS_WITHOUT_FC = {18: 11_689_512 - 513_000, 34: 21_797_672 - 513_000, 50: 25_557_032 - 2_049_000}


@pytest.mark.parametrize("depth, out_stage, stride, hw, channels", [
    ("tiny", 4, 16, (96, 160), 128),
    ("tiny", 3, 8, (96, 160), 64),
    (18, 4, 32, (64, 96), 512),
    (34, 3, 16, (64, 96), 256),
    (50, 4, 32, (64, 96), 2048),
])
def test_output_shape_and_stride(depth, out_stage, stride, hw, channels):
    torch.manual_seed(0)
    backbone = ImageBackbone(BackboneConfig(depth=depth, out_stage=out_stage, frozen_stages=0), dim=16)
    assert backbone.stride == stride and backbone.out_channels == 16
    assert backbone.resnet.out_channels == channels
    with torch.no_grad():
        out = backbone(torch.randn(2, 3, *hw))
    assert out.shape == (2, 16, hw[0] // stride, hw[1] // stride)


@pytest.mark.parametrize("depth", [18, 34, 50])
def test_layout_has_the_torchvision_parameter_count_and_names(depth):
    backbone = ImageBackbone(BackboneConfig(depth=depth, frozen_batchnorm=False, frozen_stages=0), dim=8)
    state = backbone.resnet.state_dict()
    assert sum(p.numel() for p in backbone.resnet.parameters()) == TORCHVISION_PARAMS_WITHOUT_FC[depth]
    assert state["conv1.weight"].shape == (64, 3, 7, 7)
    assert ("layer1.0.downsample.0.weight" in state) == (depth == 50)     # only bottlenecks widen in layer1
    assert state["layer2.0.downsample.0.weight"].shape == ((128, 64, 1, 1) if depth != 50 else (512, 256, 1, 1))
    assert "layer2.0.downsample.1.num_batches_tracked" in state
    if depth == 50:
        assert state["layer4.2.conv3.weight"].shape == (2048, 512, 1, 1)
        assert len(state) == 320 - 2          # torchvision resnet50 has 320 state-dict entries, 2 of them fc


def test_frozen_batchnorm_equals_batchnorm_in_eval_mode():
    g = torch.Generator().manual_seed(0)
    bn = nn.BatchNorm2d(5)
    with torch.no_grad():
        for t in (bn.weight, bn.bias, bn.running_mean):
            t.copy_(torch.randn(5, generator=g))
        bn.running_var.copy_(torch.rand(5, generator=g) + 0.5)
    frozen = FrozenBatchNorm2d(5)
    frozen.load_state_dict(bn.state_dict())          # num_batches_tracked is accepted and dropped
    x = torch.randn(2, 5, 3, 4, generator=g)
    assert torch.allclose(frozen(x), bn.eval()(x), atol=1e-6)
    assert list(frozen.parameters()) == []


def test_frozen_stages_get_no_gradient_and_keep_their_statistics_in_train_mode():
    torch.manual_seed(0)
    config = BackboneConfig(depth="tiny", frozen_stages=2, frozen_batchnorm=False)
    backbone = ImageBackbone(config, dim=8).train()
    r = backbone.resnet
    before = {name: m.running_mean.clone() for name, m in r.named_modules() if isinstance(m, nn.BatchNorm2d)}
    backbone(torch.randn(2, 3, 32, 48)).square().mean().backward()
    for module in (r.conv1, r.bn1, r.layer1, r.layer2):
        assert all(not p.requires_grad and p.grad is None for p in module.parameters())
    for module in (r.layer3, r.layer4, backbone.neck):
        assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in module.parameters())
    for name, m in r.named_modules():
        if isinstance(m, nn.BatchNorm2d):
            frozen = name == "bn1" or name.startswith(("layer1", "layer2"))
            assert m.training != frozen, name
            assert torch.equal(m.running_mean, before[name]) == frozen, name


def test_frozen_batchnorm_statistics_do_not_change_in_train_mode():
    torch.manual_seed(0)
    backbone = ImageBackbone(BackboneConfig(depth="tiny", frozen_stages=1, frozen_batchnorm=True), dim=8).train()
    assert not any(isinstance(m, nn.BatchNorm2d) for m in backbone.modules())
    before = {k: v.clone() for k, v in backbone.resnet.state_dict().items()}
    out = backbone(torch.randn(2, 3, 32, 48))
    out.mean().backward()
    assert all(torch.equal(v, before[k]) for k, v in backbone.resnet.state_dict().items())
    assert backbone.resnet.layer2[0].conv1.weight.grad is not None
    assert backbone.resnet.layer1[0].conv1.weight.grad is None


def _torchvision_style_file(tmp_path, backbone):
    """The backbone's ResNet saved as torchvision does, fc included."""
    state = dict(backbone.resnet.state_dict())
    state["fc.weight"], state["fc.bias"] = torch.zeros(1000, 512), torch.zeros(1000)
    path = tmp_path / "resnet18.pth"
    torch.save(state, path)
    return path, state


def test_state_dict_with_torchvision_names_round_trips(tmp_path):
    torch.manual_seed(0)
    source = ImageBackbone(BackboneConfig(depth=18, frozen_batchnorm=False, frozen_stages=0), dim=8)
    with torch.no_grad():           # non-trivial statistics so that the batch norms matter
        for m in source.modules():
            if isinstance(m, nn.BatchNorm2d):
                m.running_mean.uniform_(-0.1, 0.1)
                m.running_var.uniform_(0.5, 1.5)
    path, _ = _torchvision_style_file(tmp_path, source)
    torch.manual_seed(1)
    target = ImageBackbone(BackboneConfig(depth=18, frozen_batchnorm=True, frozen_stages=1), dim=8)
    target.load_pretrained(path)
    from_config = ImageBackbone(BackboneConfig(depth=18, pretrained_path=str(path)), dim=8)
    images = torch.randn(1, 3, 64, 64)
    with torch.no_grad():
        expected = source.eval().resnet(images)
        assert torch.allclose(target.resnet(images), expected, atol=1e-5)
        assert torch.allclose(from_config.resnet(images), expected, atol=1e-5)
    # A C4 backbone takes the same file and ignores layer4.
    c4 = ImageBackbone(BackboneConfig(depth=18, out_stage=3, frozen_batchnorm=False), dim=8)
    c4.load_pretrained(path)
    assert torch.equal(c4.resnet.layer3[1].conv2.weight, source.resnet.layer3[1].conv2.weight)


def test_wrong_keys_or_shapes_give_a_clear_error(tmp_path):
    torch.manual_seed(0)
    source = ImageBackbone(BackboneConfig(depth=18, frozen_batchnorm=False, frozen_stages=0), dim=8)
    path, state = _torchvision_style_file(tmp_path, source)
    renamed = dict(state)
    renamed["layer1.0.conv_one.weight"] = renamed.pop("layer1.0.conv1.weight")
    torch.save(renamed, path)
    target = ImageBackbone(BackboneConfig(depth=18), dim=8)
    with pytest.raises(ValueError, match=r"resnet18\.pth.*layer1\.0\.conv1\.weight.*layer1\.0\.conv_one\.weight"):
        target.load_pretrained(path)
    with pytest.raises(ValueError, match="missing keys"):
        ImageBackbone(BackboneConfig(depth=34), dim=8).load_pretrained(path.parent / "resnet18.pth")
    reshaped = dict(state)
    reshaped["conv1.weight"] = torch.zeros(64, 3, 3, 3)
    torch.save(reshaped, path)
    with pytest.raises(ValueError, match=r"conv1\.weight \(64, 3, 3, 3\)"):
        target.load_pretrained(path)


def test_a_file_that_is_not_a_state_dict_gives_a_clear_error(tmp_path):
    target = ImageBackbone(BackboneConfig(depth=18), dim=8)
    (tmp_path / "notes.pth").write_text("not weights\n")
    with pytest.raises(ValueError, match=r"notes\.pth: not a readable torch state dict"):
        target.load_pretrained(tmp_path / "notes.pth")
    torch.save([torch.zeros(1)], tmp_path / "list.pth")
    with pytest.raises(ValueError, match=r"list\.pth does not hold a state dict \(got list\)"):
        target.load_pretrained(tmp_path / "list.pth")


def test_bad_inputs_are_rejected():
    backbone = ImageBackbone(BackboneConfig(depth="tiny", frozen_stages=0), dim=8)
    with pytest.raises(ValueError, match=r"\(N, 3, H, W\)"):
        backbone(torch.zeros(1, 6, 3, 32, 32))
    with pytest.raises(ValueError, match="depth"):
        ImageBackbone(dataclasses.replace(BackboneConfig(), depth=101), dim=8)
