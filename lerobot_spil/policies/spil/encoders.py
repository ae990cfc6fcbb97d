"""Per-frame encoders of HULC's f_Φ (shared by ``spil`` and ``hulc``): static and gripper camera networks, the
optional state encoder, the state setting's encoder of robot_obs + scene_obs, and the frame gathering (random
shifts) that feeds the cameras.

The layouts are chosen for CPU training speed, with the parameters (and so the checkpoints) of the plain
networks: frames are gathered straight into channels-last, space-to-depth form (``gather_frames``), NatureCNN's
8×8 stride-4 first convolution runs as the equivalent 2×2 stride-1 convolution on that form with the image
normalisation folded in (``SpaceToDepthConv2d``), the spatial softmax has a closed-form backward, the conv stack's
ReLUs mask gradients in place, and the gripper head reads the feature maps in their memory order.
"""

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn

from lerobot_spil.datasets.schema import ROBOT_OBS_NAMES, SCENE_OBS_NAMES
from lerobot_spil.policies.layers import make_mlp

FIRST_CONV_STRIDE = 4  # NatureCNN's first layer: 8×8 kernel, stride 4; frames are packed by this factor


def gather_frames(
    images: Tensor,
    index: Tensor | None = None,
    shift_pad: int = 0,
    dtype: torch.dtype | None = None,
    space_to_depth: int = 1,
) -> Tensor:
    """``images[index]`` (all frames when ``index`` is None, values kept in [0, 1]: the first convolution applies
    the code's Normalize(0.5, 0.5)), with an optional DrQ-style random shift: replicate-pad by ``shift_pad`` pixels
    and crop back at a random integer offset, independently per frame (the original RandomShiftsAug, which
    grid_samples at integer offsets). ``dtype``: of the result (bf16 under autocast, so the convolutions need no
    cast of their own).

    The result is channels-last (NHWC), the layout oneDNN's convolutions run fastest in on CPU (about 2× for
    forward and backward here). With ``space_to_depth`` = s > 1 it is ``F.pixel_unshuffle(frames, s)`` (rows and
    columns past a multiple of s dropped), written directly in that form: (N, C·s², H/s, W/s).
    The shift runs frame by frame while each padded frame is in cache: several times faster on CPU than padding
    the whole batch and gathering crops with advanced indexing.
    """
    m, c, h, w = images.shape
    s = space_to_depth
    h, w = h - h % s, w - w % s
    n = m if index is None else index.numel()
    out = torch.empty(n, c * s * s, h // s, w // s, dtype=dtype or images.dtype, device=images.device,
                      memory_format=torch.channels_last)  # fmt: skip
    # The same memory seen as (n, c, h/s, s, w/s, s): a frame's pixels go where pixel_unshuffle puts them.
    frames = out.permute(0, 2, 3, 1).view(n, h // s, w // s, c, s, s).permute(0, 3, 1, 4, 2, 5)
    if shift_pad == 0:
        picked = (images if index is None else images[index])[..., :h, :w]
        frames.copy_(picked.reshape(n, c, h // s, s, w // s, s))
        return out
    rows = range(m) if index is None else index.tolist()
    offsets = torch.randint(0, 2 * shift_pad + 1, (n, 2)).tolist()
    pads = (shift_pad,) * 4
    for k, (i, (dy, dx)) in enumerate(zip(rows, offsets, strict=True)):
        padded = F.pad(images[i : i + 1], pads, mode="replicate")
        frames[k] = padded[0, :, dy : dy + h, dx : dx + w].view(c, h // s, s, w // s, s)
    return out


class SpaceToDepthConv2d(nn.Conv2d):
    """NatureCNN's first layer (8×8 kernel, stride 4) on frames in [0, 1] from ``gather_frames(...,
    space_to_depth=stride)``: the code's Normalize(0.5, 0.5) followed by the convolution.

    Computed as the equivalent stride-1 convolution with a (kernel/stride)² kernel over C·stride² channels, with
    the normalisation folded into the weights: conv(2x − 1; w, b) = conv(x; 2w, b − Σw). Same parameters and state
    dict as ``nn.Conv2d``; on CPU about 2× faster forward + backward (oneDNN handles 3-channel, 8×8-kernel weight
    gradients poorly) and no normalisation pass over the frames. At inference the folded weights are cached."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, stride: int):
        if kernel_size % stride:
            raise ValueError(f"kernel_size={kernel_size} must be a multiple of stride={stride}")
        super().__init__(in_channels, out_channels, kernel_size, stride=stride)
        self._folded_cache: tuple | None = None

    def folded_weights(self) -> tuple[Tensor, Tensor]:
        """(2·weight with weight[o, c, a·s + i, b·s + j] at [o, c·s² + i·s + j, a, b] (pixel_unshuffle's channel
        order), bias − Σ weight)."""
        key = (self.weight._version, self.bias._version, self.weight.data_ptr(), self.weight.dtype)
        if not torch.is_grad_enabled() and self._folded_cache is not None and self._folded_cache[0] == key:
            return self._folded_cache[1]
        o, c, k, _ = self.weight.shape
        s = self.stride[0]
        packed = (
            self.weight.view(o, c, k // s, s, k // s, s).permute(0, 1, 3, 5, 2, 4).reshape(o, c * s * s, k // s, k // s)
        )
        folded = (packed.mul(2.0).contiguous(memory_format=torch.channels_last), self.bias - self.weight.sum((1, 2, 3)))
        self._folded_cache = (key, folded) if not torch.is_grad_enabled() else None
        return folded

    def forward(self, packed: Tensor) -> Tensor:
        s = self.stride[0]
        if packed.shape[1] != self.in_channels * s * s:
            raise ValueError(
                f"expected space-to-depth frames with {self.in_channels * s * s} channels (gather_frames(..., "
                f"space_to_depth={s})), got shape {tuple(packed.shape)}"
            )
        weight, bias = self.folded_weights()
        return F.conv2d(packed, weight, bias)


class _SpatialSoftmaxFunction(torch.autograd.Function):
    """Expected coordinates of a softmax over positions, with the backward in closed form:
    ∂k/∂logit_p = softmax_p · (coord_p − k), so one pass over the softmax instead of autograd's four."""

    @staticmethod
    def forward(ctx, logits: Tensor, coords: Tensor) -> Tensor:  # (n, P, c), (P, 2) → (n, c, 2)
        attention = logits.softmax(1)
        keypoints = attention.transpose(1, 2) @ coords.to(attention.dtype)
        ctx.save_for_backward(attention, coords, keypoints)
        ctx.logits_dtype = logits.dtype
        return keypoints

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor, None]:
        attention, coords, keypoints = ctx.saved_tensors
        grad = grad.to(attention.dtype)
        coords = coords.to(attention.dtype)[:, :, None]  # (P, 2, 1)
        # (coord_p − k) · g for every (n, P, c), in pointwise passes (a batched matmul with an inner size of 2 is
        # several times slower on CPU).
        grad_logits = torch.mul(coords[:, 0], grad[:, None, :, 0])
        grad_logits.addcmul_(coords[:, 1], grad[:, None, :, 1]).sub_((keypoints * grad).sum(-1)[:, None])
        return grad_logits.mul_(attention).to(ctx.logits_dtype), None


class SpatialSoftmax(nn.Module):
    """Expected (x, y) image coordinates of each feature map's softmax (HULC, temperature 1) → (n, 2c) as
    [x of every channel, y of every channel]."""

    def __init__(self):
        super().__init__()
        self._coords: tuple | None = None  # ((h, w, device), coordinates)

    def coordinates(self, h: int, w: int, device: torch.device) -> Tensor:
        """(h·w, 2): the (x, y) in [-1, 1] of each position in (h, w) order (cached per map size)."""
        if self._coords is None or self._coords[0] != (h, w, device):
            with torch.inference_mode(False), torch.no_grad():
                ys = torch.linspace(-1, 1, h, device=device)
                xs = torch.linspace(-1, 1, w, device=device)
                self._coords = ((h, w, device), torch.stack([xs.repeat(h), ys.repeat_interleave(w)], dim=1))
        return self._coords[1]

    def forward(self, features: Tensor) -> Tensor:
        n, c, h, w = features.shape
        # Positions in (h, w) order over a (n, h·w, c) view of channels-last features, so the gradient reaching
        # the convolutions is channels-last too (a mixed-layout conv backward is ~2× slower on CPU).
        logits = features.permute(0, 2, 3, 1).reshape(n, h * w, c)
        keypoints = _SpatialSoftmaxFunction.apply(logits, self.coordinates(h, w, features.device))
        return keypoints.transpose(1, 2).reshape(n, 2 * c)


class _ReLUInPlace(torch.autograd.Function):
    """ReLU in place forward and backward. Forward: a conv's backward needs its input, not its output, so no
    activation copy is kept. Backward: the gradient is masked where it arrives instead of into a new tensor,
    which on CPU saves a fresh (page-faulting) allocation the size of each activation (~1 GB a step at 32+32
    windows). Only for gradients that reach it from a single consumer's own backward (a conv, the spatial
    softmax, a linear layer), never from a node that hands one tensor to several inputs."""

    @staticmethod
    def forward(ctx, x: Tensor) -> Tensor:
        x.relu_()
        ctx.mark_dirty(x)
        ctx.save_for_backward(x)
        return x

    @staticmethod
    def backward(ctx, grad: Tensor) -> Tensor:
        (out,) = ctx.saved_tensors
        dense = grad.is_contiguous() or grad.is_contiguous(memory_format=torch.channels_last)
        if not dense or grad.shape != out.shape:  # e.g. an expanded gradient: not writable element by element
            return torch.ops.aten.threshold_backward(grad, out, 0)
        return torch.ops.aten.threshold_backward.grad_input(grad, out, 0, grad_input=grad)


class ConvReLU(nn.ReLU):
    """``nn.ReLU(inplace=True)`` for NatureCNN's conv stack, with the in-place backward of ``_ReLUInPlace``."""

    def __init__(self):
        super().__init__(inplace=True)

    def forward(self, x: Tensor) -> Tensor:
        return _ReLUInPlace.apply(x) if torch.is_grad_enabled() and x.requires_grad else x.relu_()


def _nature_convs() -> nn.Sequential:
    return nn.Sequential(
        SpaceToDepthConv2d(3, 32, 8, stride=FIRST_CONV_STRIDE), ConvReLU(),
        nn.Conv2d(32, 64, 4, stride=2), ConvReLU(),
        nn.Conv2d(64, 64, 3, stride=1), ConvReLU(),
    )  # fmt: skip


class StaticImageEncoder(nn.Module):
    """HULC's static camera network: NatureCNN convs → spatial softmax → FC 512 → FC → LayerNorm.
    Input: frames from ``gather_frames(..., space_to_depth=FIRST_CONV_STRIDE)``."""

    def __init__(self, out_features: int):
        super().__init__()
        self.convs = _nature_convs()
        self.spatial_softmax = SpatialSoftmax()
        self.head = nn.Sequential(
            nn.Linear(128, 512), nn.ReLU(), nn.Linear(512, out_features), nn.LayerNorm(out_features)
        )

    def forward(self, packed_images: Tensor) -> Tensor:
        return self.head(self.spatial_softmax(self.convs(packed_images)))


class GripperImageEncoder(nn.Module):
    """HULC's gripper camera network: NatureCNN → flatten → 128 → 512 → out → LayerNorm.
    Input: frames from ``gather_frames(..., space_to_depth=FIRST_CONV_STRIDE)``."""

    def __init__(self, out_features: int, image_shape: tuple[int, int, int]):
        super().__init__()
        self.convs = _nature_convs()
        with torch.no_grad():
            self.feature_shape = tuple(
                self.convs(gather_frames(torch.zeros(1, *image_shape), space_to_depth=FIRST_CONV_STRIDE)).shape[1:]
            )
        c, h, w = self.feature_shape
        self.head = nn.Sequential(
            nn.Flatten(), nn.Linear(c * h * w, 128), nn.ReLU(), nn.Linear(128, 512), nn.ReLU(),
            nn.Linear(512, out_features), nn.LayerNorm(out_features),
        )  # fmt: skip

    def forward(self, packed_images: Tensor) -> Tensor:
        features = self.convs(packed_images)
        first = self.head[1]
        if len(features) < first.out_features or not features.is_contiguous(memory_format=torch.channels_last):
            return self.head(features)  # few frames (inference): copying them is cheaper than the weight
        # Flatten in memory (h, w, c) order with the first layer's weight permuted to match: the same function as
        # flattening (c, h, w), without a layout copy forward and a mixed-layout gradient backward.
        c, h, w = self.feature_shape
        weight = first.weight.view(-1, c, h, w).permute(0, 2, 3, 1).reshape(first.weight.shape)
        hidden = F.linear(features.permute(0, 2, 3, 1).flatten(1), weight, first.bias)
        return self.head[2:](hidden)


class StateEncoder(nn.Module):
    """Optional proprioceptive features from the raw robot_obs (…, ≥7): TCP position and gripper width normalised
    with the dataset's mean/std (buffers, saved with the weights), sin/cos of the TCP Euler angles (no wrap at ±π)
    → Linear → LayerNorm, like the image encoders' heads."""

    NORMALISED = [0, 1, 2, 6]  # robot_obs entries normalised with the stats: x, y, z (m), gripper width (m)
    EULER = slice(3, 6)  # robot_obs entries fed as sin/cos

    def __init__(self, out_features: int):
        super().__init__()
        self.register_buffer("mean", torch.zeros(len(self.NORMALISED)))
        self.register_buffer("std", torch.ones(len(self.NORMALISED)))
        self.head = nn.Sequential(
            nn.Linear(len(self.NORMALISED) + 6, out_features), nn.LayerNorm(out_features)
        )  # + sin, cos

    @torch.no_grad()
    def set_stats(self, mean: Tensor, std: Tensor) -> None:
        """Normalisation from the dataset's robot_obs statistics (15 values: [0:3] position, [6] width)."""
        self.mean.copy_(torch.as_tensor(mean, dtype=torch.float32).flatten()[self.NORMALISED])
        self.std.copy_(torch.as_tensor(std, dtype=torch.float32).flatten()[self.NORMALISED].clamp_min(1e-6))

    def forward(self, state: Tensor) -> Tensor:
        scalars = (state[..., self.NORMALISED] - self.mean) / self.std
        euler = state[..., self.EULER]
        return self.head(torch.cat([scalars, euler.sin(), euler.cos()], dim=-1))


# Columns of [robot_obs, scene_obs] that are Euler angles (TCP and block orientations), by their schema names.
STATE_OBS_EULER = [
    i for i, name in enumerate(ROBOT_OBS_NAMES + SCENE_OBS_NAMES) if name.endswith(("_ex", "_ey", "_ez"))
]
# The other columns: positions (m), joint angles (rad), articulations, lights, gripper width and action.
STATE_OBS_NORMALISED = [i for i in range(len(ROBOT_OBS_NAMES) + len(SCENE_OBS_NAMES)) if i not in STATE_OBS_EULER]
# Floor of the per-column std: a column that never moves in the training data (a block nobody touched) would
# otherwise turn a millimetre of difference at evaluation into an input of thousands.
STATE_OBS_MIN_STD = 1e-3


class StateObsEncoder(nn.Module):
    """f_Φ of CALVIN's state setting (calvin_models' ``state_obs`` = robot_obs + scene_obs, ``robot_scene``
    proprioception dims): the observation is the full robot and scene state, no camera.

    As the original, the state is normalised with the dataset's per-column mean/std (buffers, saved with the
    weights); the Euler angles of the TCP and of the blocks enter as sin/cos instead, so nothing jumps where an
    angle wraps at ±π. An MLP (``hidden_layers`` × [Linear + ReLU] → Linear) and a LayerNorm, like the image
    encoders' heads, then give the perceptual embedding (the original feeds the normalised vector itself)."""

    def __init__(self, out_features: int, hidden_dim: int, hidden_layers: int):
        super().__init__()
        self.robot_obs_dim, self.scene_obs_dim = len(ROBOT_OBS_NAMES), len(SCENE_OBS_NAMES)
        self.register_buffer("mean", torch.zeros(len(STATE_OBS_NORMALISED)))
        self.register_buffer("std", torch.ones(len(STATE_OBS_NORMALISED)))
        in_features = len(STATE_OBS_NORMALISED) + 2 * len(STATE_OBS_EULER)  # + sin, cos
        self.net = nn.Sequential(
            make_mlp(in_features, hidden_dim, hidden_layers, out_features), nn.LayerNorm(out_features)
        )

    @torch.no_grad()
    def set_stats(self, mean: Tensor, std: Tensor) -> None:
        """Normalisation from the dataset statistics of [robot_obs, scene_obs] (15 + 24 values)."""
        mean, std = (torch.as_tensor(x, dtype=torch.float32).flatten() for x in (mean, std))
        expected = self.robot_obs_dim + self.scene_obs_dim
        if mean.numel() != expected or std.numel() != expected:
            raise ValueError(
                f"state statistics hold {mean.numel()} means and {std.numel()} stds, expected {expected} "
                f"(robot_obs {self.robot_obs_dim} + scene_obs {self.scene_obs_dim})"
            )
        self.mean.copy_(mean[STATE_OBS_NORMALISED])
        self.std.copy_(std[STATE_OBS_NORMALISED].clamp_min(STATE_OBS_MIN_STD))

    def forward(self, robot_obs: Tensor, scene_obs: Tensor) -> Tensor:
        """robot_obs (…, 15), scene_obs (…, 24), raw → embedding (…, out_features)."""
        state = torch.cat([robot_obs, scene_obs.to(robot_obs.dtype)], dim=-1)
        scalars = (state[..., STATE_OBS_NORMALISED] - self.mean) / self.std
        euler = state[..., STATE_OBS_EULER]
        return self.net(torch.cat([scalars, euler.sin(), euler.cos()], dim=-1))
