"""Fast inference form of GGEV: exact re-parameterisations and cheaper execution paths.

Every change computes the same function as the faithful network (up to float rounding, within the
fixture tolerances):

- BatchNorm (eval statistics) folded into the adjacent convolution, before or after it;
- UniRepLKNet dilated re-parameterisation branches merged into one 7x7 depthwise convolution
  (Ding et al., UniRepLKNet, "structural re-parameterisation");
- ConvGRU update/reset gate convolutions fused into one convolution per GRU, the shared
  ``[h, x]`` concatenation built once per step;
- DDCA kernel logits re-associated and the neighbourhood sum run channels-first;
- the correlation volume and the hourglass kept disparity-major ``(B, D, C, H, W)``, the layout
  of the per-slice DDCA blocks, with the 3-D convolutions run as 2-D convolutions over slices
  (same arithmetic), and NDHWC weights for the full-size 3-D layers;
- the GRU's geometry lookup by direct 1-D linear interpolation (:class:`ggev.volume.LinearGeometrySampler`);
- the depth branch's fused attention (``scaled_dot_product_attention``);
- GRU upsampling features computed only for the steps that are upsampled;
- NHWC (channels-last) weights for the MobileNetV2 texture encoder, and optionally
  (``channels_last=True``) for the 2-D convolutions of the refinement loop;
- on CPU in float32, the dense stride-1 3x3 2-D convolutions (GRU loop, hidden-state and upsampling heads, stems)
  through NNPACK's Winograd F(6x6, 3x3) kernels (Lavin & Gray, "Fast Algorithms for Convolutional
  Neural Networks", 2016): the same linear map with far fewer multiplications (0.4-0.6x the time of
  oneDNN's direct kernels at the loop's shapes on an AVX2 CPU, where those convolutions are
  compute-bound); rounding differs (~1e-4 relative), well inside the fixture tolerance;
- on CPUs whose torch kernels run at AVX-512, the depth branch's ViT linears through oneDNN with
  prepacked weights and GELU fused (:class:`OneDNNLinear`; MKL's addmm stays on AVX2 CPUs);
- the GRU candidate's tanh as ``2 sigmoid(2y) - 1`` (the doubling folded into its convolution) and the
  disparity head's single-output 3x3 convolution as a 1x1 to its nine taps plus shifted adds;
- on CPU, freed memory kept in the process heap (:mod:`ggev.heap`), so a forward reuses mapped pages.

The result is inference-only: its state dict no longer has the official layout, so deploy after
loading the weights. Precision is not chosen here (see :func:`ggev.predict`).
"""

from __future__ import annotations

import copy
import functools

import torch
import torch.nn.functional as F
from torch import nn

from ggev.aggregation import DepthAwareDynamicConv, DilatedReparamConv, Hourglass
from ggev.features import DepthwiseSeparable, InvertedResidual, TextureEncoder
from ggev.layers import LEAKY_SLOPE, ConvBN
from ggev.refinement import ConvGRUCell, SelectiveConvGRU
from ggev.volume import LinearGeometrySampler, groupwise_correlation_volume

#: Revision of the deployed form's arithmetic, part of a fast run's method provenance (so its cache
#: fingerprint): bumped whenever the form's rounding changes, so cached fast predictions recompute.
#: 2: Winograd 3x3 convolutions and the linear geometry lookup. 3: oneDNN ViT linears where the CPU
#: prefers them; the CPU-dependent choices in force are named by :func:`fast_kernels` beside it.
FAST_FORM = 3

_CONVS = (nn.Conv2d, nn.Conv3d, nn.ConvTranspose2d, nn.ConvTranspose3d)
_NORMS = (nn.BatchNorm2d, nn.BatchNorm3d)


def _bn_affine(bn: nn.modules.batchnorm._BatchNorm) -> tuple[torch.Tensor, torch.Tensor]:
    """Eval-mode BatchNorm as ``x * scale + shift`` per channel."""
    scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    return scale, bn.bias - bn.running_mean * scale


def _with_parameters(conv: nn.Module, weight: torch.Tensor, bias: torch.Tensor) -> nn.Module:
    """A copy of ``conv`` (same type and hyper-parameters) carrying ``weight`` and a bias."""
    fused = copy.deepcopy(conv)
    fused.weight = nn.Parameter(weight.detach().clone(), requires_grad=False)
    fused.bias = nn.Parameter(bias.detach().clone(), requires_grad=False)
    return fused


def fuse_conv_bn(conv: nn.Module, bn: nn.Module) -> nn.Module:
    """``bn(conv(x))`` as one convolution (plain or transposed, 2-D or 3-D, any groups)."""
    scale, shift = _bn_affine(bn)
    bias = conv.bias if conv.bias is not None else torch.zeros_like(shift)
    weight = conv.weight
    if isinstance(conv, (nn.ConvTranspose2d, nn.ConvTranspose3d)):
        # Transposed weights are (in, out / groups, k...); output channel o = group * (out/groups) + j.
        groups = conv.groups
        w = weight.reshape(groups, weight.shape[0] // groups, *weight.shape[1:])
        s = scale.reshape(groups, 1, -1, *([1] * (weight.ndim - 2)))
        weight = (w * s).reshape(weight.shape)
    else:
        weight = weight * scale.reshape(-1, *([1] * (weight.ndim - 1)))
    return _with_parameters(conv, weight, bias * scale + shift)


def fuse_bn_pointwise(bn: nn.Module, conv: nn.Conv2d) -> nn.Conv2d:
    """``conv(bn(x))`` as one convolution; exact only for an unpadded 1x1 convolution."""
    if conv.kernel_size != (1, 1) or conv.padding != (0, 0) or conv.groups != 1:
        raise ValueError("a BatchNorm can be folded into the following convolution only if it is a dense 1x1")
    scale, shift = _bn_affine(bn)
    weight = conv.weight * scale.view(1, -1, 1, 1)
    bias = conv.bias if conv.bias is not None else torch.zeros(conv.out_channels, dtype=shift.dtype, device=shift.device)
    bias = bias + conv.weight.flatten(1) @ shift
    return _with_parameters(conv, weight, bias)


def _dilated_as_dense(kernel: torch.Tensor, dilation: int) -> torch.Tensor:
    """A dilated ``k x k`` kernel as the equivalent dense ``d(k-1)+1`` kernel (zeros between taps)."""
    if dilation == 1:
        return kernel
    out, inp, k, _ = kernel.shape
    size = dilation * (k - 1) + 1
    dense = kernel.new_zeros(out, inp, size, size)
    dense[:, :, ::dilation, ::dilation] = kernel
    return dense


def merge_dilated_reparam(block: DilatedReparamConv) -> nn.Conv2d:
    """The single 7x7 depthwise convolution (with bias) equal to the block's branches and BatchNorms."""
    origin = fuse_conv_bn(block.lk_origin, block.origin_bn)
    weight, bias = origin.weight.clone(), origin.bias.clone()
    size = weight.shape[-1]
    for k, r in block.branches:
        branch = fuse_conv_bn(getattr(block, f"dil_conv_k{k}_{r}"), getattr(block, f"dil_bn_k{k}_{r}"))
        dense = _dilated_as_dense(branch.weight, r)
        pad = (size - dense.shape[-1]) // 2
        weight = weight + F.pad(dense, [pad] * 4)
        bias = bias + branch.bias
    merged = nn.Conv2d(weight.shape[0], weight.shape[0], size, padding=size // 2, groups=weight.shape[0], bias=True)
    merged = merged.to(device=weight.device, dtype=weight.dtype)
    return _with_parameters(merged, weight, bias)


class FusedConvGRUCell(nn.Module):
    """:class:`ggev.refinement.ConvGRUCell` with the update and reset gates in one convolution, and the
    candidate's ``tanh(y)`` as ``2 sigmoid(2y) - 1`` with the doubling folded into ``convq`` (exact: a
    power-of-two scale). torch's tanh kernel took ~3x the time of its sigmoid on this CPU."""

    def __init__(self, cell: ConvGRUCell) -> None:
        super().__init__()
        weight = torch.cat((cell.convz.weight, cell.convr.weight), dim=0)
        bias = torch.cat((cell.convz.bias, cell.convr.bias), dim=0)
        gates = nn.Conv2d(cell.convz.in_channels, 2 * cell.convz.out_channels, cell.convz.kernel_size, padding=cell.convz.padding)
        self.convzr = _with_parameters(gates.to(weight.device), weight, bias)
        self.convq2 = _with_parameters(cell.convq, 2 * cell.convq.weight, 2 * cell.convq.bias)  # 2 * convq
        self.hidden_dim = cell.convz.out_channels

    def forward(self, h: torch.Tensor, x: torch.Tensor, hx: torch.Tensor) -> torch.Tensor:
        z, r = torch.sigmoid(self.convzr(hx)).split(self.hidden_dim, dim=1)
        q = torch.sigmoid(self.convq2(torch.cat((r * h, x), dim=1))).mul_(2).sub_(1)  # tanh(convq(.))
        return torch.lerp(h, q, z)  # (1 - z) h + z q


class FusedSelectiveConvGRU(nn.Module):
    """:class:`ggev.refinement.SelectiveConvGRU` with fused gates and one shared ``[h, x]``."""

    def __init__(self, gru: SelectiveConvGRU) -> None:
        super().__init__()
        self.small_gru = FusedConvGRUCell(gru.small_gru)
        self.large_gru = FusedConvGRUCell(gru.large_gru)

    def forward(self, att: torch.Tensor, h: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        hx = torch.cat((h, x), dim=1)
        small = self.small_gru(h, x, hx)
        large = self.large_gru(h, x, hx)
        return torch.lerp(large, small, att)  # small * att + large * (1 - att)


class SlicedConv3d(nn.Module):
    """A 3-D convolution (kernel 1 or 3 in depth, depth stride 1 or 2) run as 2-D convolutions on a
    disparity-major ``(B, D, C, H, W)`` volume, optionally followed by LeakyReLU.

    ``conv3d(x)[d] = sum_kd conv2d(x[s d - p + kd], w[:, :, kd])``: one 2-D convolution per input
    slice with the depth taps stacked as output channels, then the taps summed at their output
    depth. Same arithmetic as the 3-D convolution (oneDNN runs small-channel 3-D kernels slowly).
    """

    def __init__(self, conv: nn.Conv3d, leaky: bool) -> None:
        super().__init__()
        kd, kh, kw = conv.kernel_size
        sd, sh, sw = conv.stride
        pd, ph, pw = conv.padding
        if conv.groups != 1 or conv.dilation != (1, 1, 1) or (kd, pd, sd) not in ((1, 0, 1), (3, 1, 1), (3, 1, 2)):
            raise ValueError(f"unsupported 3-D convolution for slicing: {conv}")
        self.depth_kernel, self.depth_stride, self.leaky = kd, sd, leaky
        self.stride, self.padding = (sh, sw), (ph, pw)
        self.out_channels = conv.out_channels
        weight = conv.weight.detach()
        taps = [weight[:, :, i] for i in range(kd)]  # each (O, C, kh, kw)
        self.register_buffer("weight_all", torch.cat(taps, dim=0).contiguous())  # (kd * O, C, kh, kw)
        self.register_buffer("weight_centre", taps[kd // 2].contiguous())
        self.register_buffer("weight_outer", torch.cat((taps[0], taps[-1]), dim=0).contiguous())
        bias = conv.bias.detach() if conv.bias is not None else torch.zeros(conv.out_channels, dtype=weight.dtype, device=weight.device)
        self.register_buffer("bias", bias.clone())

    def _planes(self, x: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
        b, d, c, h, w = x.shape
        y = F.conv2d(x.reshape(b * d, c, h, w), weight, stride=self.stride, padding=self.padding)
        return y.view(b, d, -1, self.out_channels, *y.shape[-2:])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        o = self.out_channels
        if self.depth_kernel == 1:
            out = self._planes(x, self.weight_all)[:, :, 0]
        elif self.depth_stride == 1:
            y = self._planes(x, self.weight_all)  # (B, D, 3, O, H, W): taps kd = 0, 1, 2
            out = y[:, :, 1].clone()
            out[:, 1:] += y[:, :-1, 0]  # input d-1 through tap 0
            out[:, :-1] += y[:, 1:, 2]  # input d+1 through tap 2
        else:
            if x.shape[1] % 2:
                raise ValueError("a depth-strided sliced convolution needs an even number of disparity slices")
            out = self._planes(x[:, 0::2], self.weight_centre)[:, :, 0].clone()  # input 2d through tap 1
            outer = self._planes(x[:, 1::2], self.weight_outer)  # odd inputs through taps 0 and 2
            out += outer[:, :, 1]  # input 2d+1 through tap 2
            out[:, 1:] += outer[:, :-1, 0]  # input 2d-1 through tap 0
        out += self.bias.view(1, 1, o, 1, 1).to(out.dtype)
        return F.leaky_relu(out, LEAKY_SLOPE) if self.leaky else out


class SlicedConvTranspose3d(nn.Module):
    """A ``ConvTranspose3d`` with kernel 4, stride 2, padding 1 (no bias) on a ``(B, D, C, H, W)`` volume,
    as one 2-D transposed convolution per input slice: output depth ``2m`` gathers taps 1 (input m)
    and 3 (input m-1), output ``2m+1`` taps 0 (input m+1) and 2 (input m)."""

    def __init__(self, conv: nn.ConvTranspose3d) -> None:
        super().__init__()
        if conv.kernel_size != (4, 4, 4) or conv.stride != (2, 2, 2) or conv.padding != (1, 1, 1) or conv.groups != 1:
            raise ValueError(f"unsupported transposed 3-D convolution for slicing: {conv}")
        weight = conv.weight.detach()  # (in, out, 4, 4, 4)
        self.out_channels = weight.shape[1]
        self.register_buffer("weight_all", torch.cat([weight[:, :, i] for i in range(4)], dim=1).contiguous())
        bias = conv.bias.detach() if conv.bias is not None else None
        self.register_buffer("bias", bias.clone() if bias is not None else None)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, d, c, h, w = x.shape
        o = self.out_channels
        y = F.conv_transpose2d(x.reshape(b * d, c, h, w), self.weight_all, stride=2, padding=1)
        y = y.view(b, d, 4, o, 2 * h, 2 * w)
        out = y.new_empty(b, d, 2, o, 2 * h, 2 * w)
        out[:, :, 0] = y[:, :, 1]
        out[:, 1:, 0] += y[:, :-1, 3]
        out[:, :, 1] = y[:, :, 2]
        out[:, :-1, 1] += y[:, 1:, 0]
        out = out.view(b, 2 * d, o, 2 * h, 2 * w)
        if self.bias is not None:
            out += self.bias.view(1, 1, o, 1, 1).to(out.dtype)
        return out


class SlicedHourglass(nn.Module):
    """:class:`ggev.aggregation.Hourglass` on a disparity-major ``(B, D, C, H, W)`` correlation volume.

    The DDCA blocks already work on ``(B*D, C, H, W)`` slices, so keeping the volume disparity-major
    removes every layout change between the 3-D convolutions and the per-slice blocks.
    """

    def __init__(self, hourglass: Hourglass) -> None:
        super().__init__()
        self.feature_att_4 = hourglass.feature_att_4
        self.conv1 = nn.Sequential(*(SlicedConv3d(m.conv, m.relu) for m in hourglass.conv1))
        self.conv2 = nn.Sequential(*(SlicedConv3d(m.conv, m.relu) for m in hourglass.conv2))
        self.agg_1 = nn.Sequential(*(SlicedConv3d(m.conv, m.relu) for m in hourglass.agg_1))
        self.dynamicconv1 = hourglass.dynamicconv1
        self.dynamicconv2 = hourglass.dynamicconv2
        for up in (hourglass.conv1_up, hourglass.conv0_up):
            if up.use_bn or up.relu:
                raise ValueError("the hourglass's transposed convolutions carry no norm or activation")
        self.conv1_up = SlicedConvTranspose3d(hourglass.conv1_up.conv)
        # The last up-sampling stays a 3-D transposed convolution (NDHWC weights: faster than slicing
        # at full volume size) and returns the official (B, C, D, H, W) layout.
        self.conv0_up = hourglass.conv0_up.conv.to(memory_format=torch.channels_last_3d)

    @staticmethod
    def _ddca(block: DepthAwareDynamicConv, volume: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        b, d, c, h, w = volume.shape
        return block(volume.reshape(b * d, c, h, w), context, d).view(b, d, c, h, w)

    def forward(self, volume: torch.Tensor, features: list[torch.Tensor]) -> torch.Tensor:
        """``(B, D, C, H, W)`` correlation volume -> ``(B, C, D, H, W)`` geometry encoding volume."""
        gate = torch.sigmoid(self.feature_att_4.feat_att(features[0])).unsqueeze(1)
        x = volume * gate
        conv1 = self._ddca(self.dynamicconv1, self.conv1(x), features[1])
        x = self._ddca(self.dynamicconv2, self.conv2(conv1), features[2])
        x = self.agg_1(torch.cat((self.conv1_up(x), conv1), dim=2))
        return self.conv0_up(x.permute(0, 2, 1, 3, 4))


def winograd_available() -> bool:
    """Whether this torch build has NNPACK on this CPU (the call also initialises NNPACK)."""
    return bool(torch._nnpack_available())


def _cpu_autocast() -> bool:
    try:
        return torch.is_autocast_enabled("cpu")
    except TypeError:  # torch < 2.4 has no device argument
        return torch.is_autocast_cpu_enabled()


def _plain_cpu_float32(x: torch.Tensor, weight: torch.Tensor) -> bool:
    """Whether NNPACK's and oneDNN's prepacked kernels apply: plain float32 CPU tensors only (autocast, bf16
    and CUDA take the usual path)."""
    return (x.device.type == "cpu" and x.dtype == torch.float32 and weight.dtype == torch.float32
            and not _cpu_autocast())


def conv2d_3x3(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    """A dense stride-1 3x3 convolution with padding 1, by Winograd (NNPACK) where it applies."""
    if _plain_cpu_float32(x, weight):
        return torch._nnpack_spatial_convolution(x, weight, bias, [1, 1])
    return F.conv2d(x, weight, bias, padding=1)


def winograd_eligible(conv: nn.Module) -> bool:
    """A plain dense 3x3 stride-1 ``nn.Conv2d`` with padding 1 and enough channels for Winograd to pay."""
    return (type(conv) is nn.Conv2d and conv.kernel_size == (3, 3) and conv.stride == (1, 1)
            and conv.padding == (1, 1) and conv.dilation == (1, 1) and conv.groups == 1
            and conv.padding_mode == "zeros" and conv.in_channels >= WINOGRAD_MIN_CHANNELS)


#: Narrower inputs gain little from the transforms (measured on the update block's shapes).
WINOGRAD_MIN_CHANNELS = 16


class WinogradConv2d(nn.Module):
    """A 3x3 stride-1 ``nn.Conv2d`` (padding 1) run by :func:`conv2d_3x3`; same weights and bias."""

    def __init__(self, conv: nn.Conv2d) -> None:
        super().__init__()
        if not winograd_eligible(conv):
            raise ValueError(f"not a dense 3x3 stride-1 convolution with padding 1: {conv}")
        self.weight = conv.weight
        self.bias = conv.bias
        self.in_channels, self.out_channels = conv.in_channels, conv.out_channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return conv2d_3x3(x, self.weight, self.bias)


class TapSumConv2d(nn.Module):
    """A 3x3 stride-1 ``nn.Conv2d`` (padding 1) with ONE output channel as a 1x1 convolution to its nine
    taps plus nine shifted adds: ``sum_t shift_t(w_t . x)``. The same linear map; a single-output 3x3
    convolution runs far below the GEMM rate in oneDNN and NNPACK (the disparity head's 128 -> 1)."""

    def __init__(self, conv: nn.Conv2d) -> None:
        super().__init__()
        if not (type(conv) is nn.Conv2d and conv.out_channels == 1 and conv.kernel_size == (3, 3)
                and conv.stride == (1, 1) and conv.padding == (1, 1) and conv.dilation == (1, 1)
                and conv.groups == 1 and conv.padding_mode == "zeros"):
            raise ValueError(f"not a single-output dense 3x3 stride-1 convolution with padding 1: {conv}")
        weight = conv.weight.detach()  # (1, C, 3, 3) -> (9, C, 1, 1), tap t = 3 kh + kw
        self.register_buffer("taps", weight[0].permute(1, 2, 0).reshape(9, -1, 1, 1).contiguous())
        bias = conv.bias.detach() if conv.bias is not None else weight.new_zeros(1)
        self.register_buffer("bias", bias.clone())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        height, width = x.shape[-2:]
        padded = F.pad(F.conv2d(x, self.taps.to(x.dtype)), (1, 1, 1, 1))  # (B, 9, H + 2, W + 2)
        out = padded[:, 4:5, 1 : height + 1, 1 : width + 1] + self.bias.to(x.dtype).view(1, 1, 1, 1)
        for tap in (0, 1, 2, 3, 5, 6, 7, 8):
            kh, kw = divmod(tap, 3)
            out += padded[:, tap : tap + 1, kh : kh + height, kw : kw + width]
        return out


def use_winograd(root: nn.Module) -> int:
    """Swap every eligible convolution under ``root`` for :class:`WinogradConv2d`, in place; returns how
    many were swapped (none without NNPACK).

    The hourglass's sliced 3-D convolutions stay on oneDNN: NNPACK's batched path was slower on their
    many small planes (1.4-1.5x the time at their shapes; benchmarks/results/model_cpu_attempts.md).
    """
    if not winograd_available():
        return 0
    swapped = 0
    for module in list(root.modules()):
        for name, child in list(module.named_children()):
            if winograd_eligible(child):
                setattr(module, name, WinogradConv2d(child))
                swapped += 1
    return swapped


def onednn_linear_preferred() -> bool:
    """Whether the ViT's linears should run by oneDNN with prepacked weights on this CPU.

    Measured on an AVX-512 EPYC (Zen 4): 0.80-0.86x of MKL's addmm at the ViT-S shapes with 1 thread,
    0.55-0.72x with 2; on the earlier AVX2 EPYC oneDNN (then as 1x1 convolutions) was 1.1-2.3x slower,
    so it is chosen only where torch's CPU kernels run at AVX-512 (or above).
    """
    capability = getattr(torch.backends.cpu, "get_cpu_capability", lambda: "")()
    return (capability.startswith("AVX512") or capability.startswith("AMX")) and torch.backends.mkldnn.is_available() \
        and hasattr(torch.ops.mkldnn, "_linear_pointwise")


def fast_kernels(device: torch.device | str = "cpu") -> list[str]:
    """The CPU-dependent kernel choices a model deployed on ``device`` runs with (part of a fast run's
    provenance, so a prediction made with other kernels, hence other rounding, is not reused)."""
    if torch.device(device).type != "cpu":
        return []
    return [name for name, used in (("winograd", winograd_available()), ("onednn-linear", onednn_linear_preferred())) if used]


class OneDNNLinear(nn.Module):
    """An ``nn.Linear`` (optionally followed by GELU) run by oneDNN with its weight prepacked once.

    Plain float32 CPU inputs only; anything else (autocast, CUDA) takes ``F.linear`` with the same weight.
    """

    def __init__(self, linear: nn.Linear, activation: str = "none") -> None:
        super().__init__()
        if activation not in ("none", "gelu"):
            raise ValueError(f"unsupported activation {activation!r}")
        self.weight, self.bias = linear.weight, linear.bias
        self.activation = activation
        # not a buffer: an opaque oneDNN tensor, packed from the weight at the first CPU call, never saved,
        # copied or moved (copies and pickles repack)
        self._packed: torch.Tensor | None = None

    def __getstate__(self) -> dict:
        return {**super().__getstate__(), "_packed": None}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if _plain_cpu_float32(x, self.weight):
            if self._packed is None:
                self._packed = torch.ops.mkldnn._reorder_linear_weight(self.weight.detach(), None)
            return torch.ops.mkldnn._linear_pointwise(x, self._packed, self.bias, self.activation, [],
                                                      "none" if self.activation == "gelu" else "")
        y = F.linear(x, self.weight, self.bias)
        return F.gelu(y) if self.activation == "gelu" else y


class FusedMlp(nn.Module):
    """:class:`ggev.depth.vit.Mlp` with GELU fused into the first oneDNN linear."""

    def __init__(self, mlp: nn.Module) -> None:
        super().__init__()
        self.fc1 = OneDNNLinear(mlp.fc1, "gelu")
        self.fc2 = OneDNNLinear(mlp.fc2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.fc1(x))


def use_onednn_linear(vit: nn.Module) -> int:
    """Run every attention and MLP linear of a DINOv2 ViT by :class:`OneDNNLinear`, in place; returns how many."""
    from ggev.depth.vit import Attention, Mlp

    swapped = 0
    for module in list(vit.modules()):
        if isinstance(module, Attention):
            module.qkv, module.proj = OneDNNLinear(module.qkv), OneDNNLinear(module.proj)
            swapped += 2
        for name, child in list(module.named_children()):
            if isinstance(child, Mlp):
                setattr(module, name, FusedMlp(child))
                swapped += 2
    return swapped


def _fold_sequential(sequence: nn.Sequential) -> None:
    """Fold every (conv, BN) and (BN, 1x1 conv) pair of a Sequential, leaving Identity behind."""
    for index in range(len(sequence) - 1):
        first, second = sequence[index], sequence[index + 1]
        if isinstance(first, _CONVS) and isinstance(second, _NORMS):
            sequence[index], sequence[index + 1] = fuse_conv_bn(first, second), nn.Identity()
        elif isinstance(first, _NORMS) and isinstance(second, nn.Conv2d) and second.kernel_size == (1, 1):
            sequence[index], sequence[index + 1] = nn.Identity(), fuse_bn_pointwise(first, second)


def _fold_attribute_pairs(module: nn.Module, pairs: tuple[tuple[str, str], ...]) -> None:
    for conv_name, bn_name in pairs:
        setattr(module, conv_name, fuse_conv_bn(getattr(module, conv_name), getattr(module, bn_name)))
        setattr(module, bn_name, nn.Identity())


@torch.no_grad()
def fold_batchnorms(root: nn.Module) -> None:
    """Fold every eval-mode BatchNorm of the GGEV stages into its convolution, in place."""
    for module in list(root.modules()):
        if isinstance(module, ConvBN):
            if module.use_bn:
                module.conv = fuse_conv_bn(module.conv, module.bn)
            module.bn = nn.Identity()
        elif isinstance(module, TextureEncoder):
            _fold_attribute_pairs(module, (("conv_stem", "bn1"),))
        elif isinstance(module, DepthwiseSeparable):
            _fold_attribute_pairs(module, (("conv_dw", "bn1"), ("conv_pw", "bn2")))
        elif isinstance(module, InvertedResidual):
            _fold_attribute_pairs(module, (("conv_pw", "bn1"), ("conv_dw", "bn2"), ("conv_pwl", "bn3")))
        elif isinstance(module, nn.Sequential):
            for index, child in enumerate(module):
                if isinstance(child, DilatedReparamConv):
                    module[index] = merge_dilated_reparam(child)
            _fold_sequential(module)


@torch.no_grad()
def deploy(model: nn.Module, *, channels_last: bool = False, winograd: bool = True, retain_heap: bool = True,
           onednn_linear: bool | None = None) -> nn.Module:
    """Turn a loaded :class:`ggev.GGEV` into its fast inference form, in place; returns it (eval mode).

    Args:
        model: a GGEV with its final weights loaded (the official state-dict layout is lost).
        channels_last: store the refinement loop's 2-D convolution weights NHWC (measured slower
            with oneDNN fp32 on CPU, so off by default; worth trying with CUDA half precision).
        winograd: run the stereo stages' 3x3 stride-1 convolutions by NNPACK's Winograd kernels on
            CPU in float32 (:func:`use_winograd`; elsewhere they take the usual path).
        retain_heap: from the first CPU forward on, keep freed memory in glibc's heap instead of
            returning it to the OS (:func:`ggev.heap.retain_freed_memory`: process-wide, the resident
            size stays at its high-water mark; no effect on the arithmetic).
        onednn_linear: run the depth branch's ViT linears by oneDNN with prepacked weights
            (:class:`OneDNNLinear`); None (default) decides by the CPU (:func:`onednn_linear_preferred`).
            Only for a model on CPU; its rounding differs from MKL's (~1e-5 on the depth features).
    """
    if getattr(model, "deployed", False):
        return model
    model.eval()
    stages = [child for name, child in model.named_children() if name != "depth_anything"]
    for stage in stages:
        fold_batchnorms(stage)
    for module in model.modules():
        if isinstance(module, DepthAwareDynamicConv):
            module.planar_attention = True
    model.cost_agg = SlicedHourglass(model.cost_agg)
    model.classifier.to(memory_format=torch.channels_last_3d)
    model.build_volume = functools.partial(groupwise_correlation_volume, disparity_major=True)
    model.geometry_sampler = LinearGeometrySampler
    model.update_block.gru = FusedSelectiveConvGRU(model.update_block.gru)
    model.skip_unused_masks = True
    model.retain_heap = retain_heap
    model.depth_anything.set_fast(True)
    # NHWC suits oneDNN's depthwise kernels: the MobileNetV2 encoder runs ~1.7x faster on CPU.
    model.feature.to(memory_format=torch.channels_last)
    if channels_last:
        for stage in (model.update_block, model.hnet, model.sam, model.spx_2_gru, model.spx_gru):
            stage.to(memory_format=torch.channels_last)
    on_cpu = next(model.parameters()).device.type == "cpu"
    if onednn_linear is None:
        onednn_linear = on_cpu and onednn_linear_preferred()
    if onednn_linear:
        use_onednn_linear(model.depth_anything.pretrained)
    model.update_block.disp_head.conv2 = TapSumConv2d(model.update_block.disp_head.conv2)
    if winograd:
        for name, stage in model.named_children():
            if name not in ("depth_anything", "feature"):
                use_winograd(stage)
    for parameter in model.parameters():
        parameter.requires_grad_(False)
    model.deployed = True
    return model
