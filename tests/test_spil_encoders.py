"""SPIL's per-frame encoders: the fast layouts (space-to-depth first convolution, fused spatial-softmax backward,
memory-order gripper flatten) compute exactly HULC's plain networks, forward and backward."""

import pytest
import torch
import torch.nn.functional as F  # noqa: N812

from _spil_helpers import one_thread  # noqa: F401
from lerobot_spil.policies.spil.encoders import (
    FIRST_CONV_STRIDE,
    GripperImageEncoder,
    SpaceToDepthConv2d,
    SpatialSoftmax,
    StaticImageEncoder,
    gather_frames,
)


def plain_spatial_softmax(features):
    """HULC's spatial softmax written directly (NCHW softmax over positions, expected x then y)."""
    n, c, h, w = features.shape
    attention = features.flatten(2).softmax(-1).view(n, c, h, w)
    x = (attention.sum(2) * torch.linspace(-1, 1, w)).sum(-1)
    y = (attention.sum(3) * torch.linspace(-1, 1, h)).sum(-1)
    return torch.cat([x, y], dim=1)


def plain_convs(convs, images):
    """NatureCNN with nn.Conv2d semantics (stride-4 8×8 first layer) using the same parameters."""
    x = images
    for layer in convs:
        if isinstance(layer, torch.nn.Conv2d):
            x = F.conv2d(x, layer.weight, layer.bias, stride=layer.stride)
        else:
            x = F.relu(x)
    return x


def test_spatial_softmax_finds_feature_peaks_in_either_memory_layout():
    """Each channel's output is the expected (x, y) in [-1, 1] of its softmax; NCHW and channels-last agree."""
    features = torch.full((1, 2, 5, 7), -1e4)
    features[0, 0, 0, 6] = 0.0  # top right → x = 1, y = -1
    features[0, 1, 2, 3] = 0.0  # centre → x = 0, y = 0
    out = SpatialSoftmax()(features)
    torch.testing.assert_close(out, torch.tensor([[1.0, 0.0, -1.0, 0.0]]))
    random = torch.randn(3, 4, 6, 6)
    torch.testing.assert_close(SpatialSoftmax()(random.contiguous(memory_format=torch.channels_last)),
                               SpatialSoftmax()(random))  # fmt: skip


def test_random_shift_is_a_replicate_padded_crop():
    """Training frames: each shifted by an integer offset with edge pixels repeated."""
    torch.manual_seed(0)
    images = torch.rand(4, 3, 9, 9)
    index = torch.tensor([3, 1])
    plain = gather_frames(images, index)
    torch.testing.assert_close(plain, images[index])  # values stay in [0, 1]: the first conv normalises
    assert plain.is_contiguous(memory_format=torch.channels_last)
    shifted = gather_frames(images, index, shift_pad=2)
    padded = torch.nn.functional.pad(images[index], (2, 2, 2, 2), mode="replicate")
    for k in range(2):  # each output frame is one of the 5 × 5 crops of its padded frame
        crops = [padded[k, :, dy : dy + 9, dx : dx + 9] for dy in range(5) for dx in range(5)]
        assert sum(torch.allclose(shifted[k], c) for c in crops) >= 1
    many = gather_frames(images, torch.arange(4).repeat(8), shift_pad=2)
    assert not torch.allclose(many, gather_frames(images, torch.arange(4).repeat(8)))  # frames really move


@pytest.mark.parametrize("size", [64, 66, 84])
def test_gather_frames_space_to_depth_is_pixel_unshuffle_of_the_frames(size):
    images = torch.rand(3, 3, size, size)
    index = torch.tensor([2, 0])
    plain = gather_frames(images, index)
    crop = size - size % 4
    packed = gather_frames(images, index, space_to_depth=4)
    torch.testing.assert_close(packed, F.pixel_unshuffle(plain[..., :crop, :crop], 4))
    assert packed.is_contiguous(memory_format=torch.channels_last)
    torch.manual_seed(5)
    shifted = gather_frames(images, index, shift_pad=3)
    torch.manual_seed(5)
    shifted_packed = gather_frames(images, index, shift_pad=3, space_to_depth=4)
    torch.testing.assert_close(shifted_packed, F.pixel_unshuffle(shifted[..., :crop, :crop], 4))


@pytest.mark.parametrize("size", [64, 67])
def test_space_to_depth_conv_is_normalise_then_strided_convolution(size):
    torch.manual_seed(0)
    conv = SpaceToDepthConv2d(3, 5, 8, stride=4)
    frames = torch.rand(2, 3, size, size)
    expected = F.conv2d(frames * 2 - 1, conv.weight, conv.bias, stride=4)  # Normalize(0.5, 0.5), then the conv
    packed = gather_frames(frames, space_to_depth=4)
    torch.testing.assert_close(conv(packed), expected, rtol=1e-4, atol=1e-4)
    with torch.no_grad():  # inference caches the folded weights, and notices when the weights change
        torch.testing.assert_close(conv(packed), expected, rtol=1e-4, atol=1e-4)
        conv.weight.mul_(-1.0)
        conv.bias.add_(1.0)
        torch.testing.assert_close(
            conv(packed), F.conv2d(frames * 2 - 1, conv.weight, conv.bias, stride=4), rtol=1e-4, atol=1e-4
        )
    assert set(conv.state_dict()) == {"weight", "bias"} and conv.weight.shape == (5, 3, 8, 8)
    with pytest.raises(ValueError, match="expected space-to-depth frames with 48 channels"):
        conv(frames)
    with pytest.raises(ValueError, match="kernel_size=6 must be a multiple of stride=4"):
        SpaceToDepthConv2d(3, 5, 6, stride=4)


def test_spatial_softmax_gradient_equals_autograd_of_the_plain_form():
    features = torch.randn(3, 4, 5, 7, dtype=torch.float64).contiguous(memory_format=torch.channels_last)
    features.requires_grad_(True)
    weights = torch.randn(3, 8, dtype=torch.float64)
    (SpatialSoftmax()(features) * weights).sum().backward()
    fast = features.grad.clone()
    features.grad = None
    (plain_spatial_softmax(features) * weights).sum().backward()
    torch.testing.assert_close(fast, features.grad)
    assert torch.autograd.gradcheck(lambda f: SpatialSoftmax()(f), (features.detach().requires_grad_(True),))


@pytest.mark.parametrize("encoder_cls", [StaticImageEncoder, GripperImageEncoder])
def test_encoders_compute_hulcs_plain_networks_forward_and_backward(encoder_cls):
    """Same outputs and parameter gradients as the NCHW network with a stride-4 first conv and a (c, h, w) flatten."""
    torch.manual_seed(0)
    size = 64 if encoder_cls is StaticImageEncoder else 44
    encoder = encoder_cls(8) if encoder_cls is StaticImageEncoder else encoder_cls(8, (3, size, size))
    images = torch.rand(4, 3, size, size)

    def plain(frames):
        features = plain_convs(encoder.convs, frames * 2 - 1)
        if encoder_cls is StaticImageEncoder:
            return encoder.head(plain_spatial_softmax(features))
        return encoder.head(features.flatten(1))

    weights = torch.randn(4, 8)
    (encoder(gather_frames(images, space_to_depth=FIRST_CONV_STRIDE)) * weights).sum().backward()
    fast = {name: p.grad.clone() for name, p in encoder.named_parameters()}
    encoder.zero_grad()
    out = plain(images)
    (out * weights).sum().backward()
    with torch.no_grad():
        torch.testing.assert_close(
            encoder(gather_frames(images, space_to_depth=FIRST_CONV_STRIDE)), out, rtol=1e-4, atol=1e-5
        )
    for name, p in encoder.named_parameters():
        torch.testing.assert_close(fast[name], p.grad, rtol=1e-3, atol=1e-5, msg=name)


@pytest.mark.parametrize("expanded", [False, True])
def test_conv_relu_gradient_equals_relu_for_dense_and_expanded_gradients(expanded):
    from lerobot_spil.policies.spil.encoders import ConvReLU

    x = torch.randn(2, 3, 4, 5, requires_grad=True)
    upstream = torch.randn(2, 3, 4, 5)
    grads = []
    for relu in (ConvReLU(), torch.nn.ReLU()):
        out = relu(x * 1.0)  # in place on a fresh tensor, as after a convolution
        (out.sum() if expanded else (out * upstream).sum()).backward()
        grads.append(x.grad.clone())
        x.grad = None
    torch.testing.assert_close(grads[0], grads[1])
    assert (grads[0] == 0).any() and (grads[0] != 0).any()
