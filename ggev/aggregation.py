"""Cost aggregation: 3-D hourglass with Depth-aware Dynamic Cost Aggregation (DDCA).

Paper, Method: "Depth-aware dynamic cost aggregation". Where the paper's equations simplify, this
follows the official code: the dynamic block is OverLoCK's ``DynamicConvBlock`` adapted to a cost
volume, applied to every disparity slice (``(B*D, C, H, W)``, batch outer) with the fused
texture/depth context repeated over disparities. It uses 4 heads, a 5x5 and a 7x7 dynamic kernel
predicted from the context, a dilated re-parameterisation branch as the local term, SE, a SiLU gate
and a GRN MLP.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ggev.layers import ConvBN
from ggev.neighborhood import neighborhood_weighted_sum, neighborhood_weighted_sum_planar, relative_position_bias

#: Dilated re-parameterisation branches of a 7x7 depthwise kernel (UniRepLKNet default):
#: (kernel size, dilation) of each extra depthwise branch.
DILATED_BRANCHES_7 = ((5, 1), (3, 1), (3, 2), (3, 3))


class LayerNorm2d(nn.LayerNorm):
    """LayerNorm over channels of an NCHW tensor (eps 1e-6)."""

    def __init__(self, channels: int) -> None:
        super().__init__(channels, eps=1e-6)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(x.permute(0, 2, 3, 1)).permute(0, 3, 1, 2).contiguous()


class ResidualDepthwiseConv(nn.Conv2d):
    """``x + depthwise_conv(x)`` (3x3, with bias)."""

    def __init__(self, channels: int, kernel_size: int = 3) -> None:
        super().__init__(channels, channels, kernel_size, padding=kernel_size // 2, groups=channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + super().forward(x)


class GlobalResponseNorm(nn.Module):
    """GRN (ConvNeXt V2): scale each channel by its spatial L2 norm over the channel mean of norms + 1e-6."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.gamma = nn.Parameter(torch.zeros(1, channels, 1, 1))
        self.beta = nn.Parameter(torch.zeros(1, channels, 1, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        norms = torch.linalg.vector_norm(x, ord=2, dim=(-2, -1), keepdim=True)
        scaled = norms / (norms.mean(dim=1, keepdim=True) + 1e-6)
        return (self.gamma * scaled + 1) * x + self.beta


class DilatedReparamConv(nn.Module):
    """UniRepLKNet dilated re-parameterisation block, training-time form (7x7 depthwise).

    ``BN(dw7x7(x)) + sum_b BN_b(dilated_dw_b(x))``; :func:`ggev.deploy` merges it into one 7x7
    depthwise convolution with bias.
    """

    def __init__(self, channels: int, kernel_size: int = 7) -> None:
        super().__init__()
        if kernel_size != 7:
            raise ValueError("GGEV uses a 7x7 dilated re-parameterisation block")
        self.branches = DILATED_BRANCHES_7
        self.lk_origin = nn.Conv2d(channels, channels, kernel_size, padding=kernel_size // 2, groups=channels, bias=False)
        self.origin_bn = nn.BatchNorm2d(channels)
        for k, r in self.branches:
            padding = (r * (k - 1) + 1) // 2
            conv = nn.Conv2d(channels, channels, k, padding=padding, dilation=r, groups=channels, bias=False)
            self.add_module(f"dil_conv_k{k}_{r}", conv)
            self.add_module(f"dil_bn_k{k}_{r}", nn.BatchNorm2d(channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.origin_bn(self.lk_origin(x))
        for k, r in self.branches:
            out = out + getattr(self, f"dil_bn_k{k}_{r}")(getattr(self, f"dil_conv_k{k}_{r}")(x))
        return out


class SqueezeExcite(nn.Module):
    """Channel attention: global average, 1x1 (to max(16, C/8)), GELU, 1x1, sigmoid."""

    def __init__(self, channels: int, reduction: int = 8) -> None:
        super().__init__()
        inner = max(16, channels // reduction)
        self.proj = nn.Sequential(
            nn.AdaptiveAvgPool2d(1),
            nn.Conv2d(channels, inner, 1),
            nn.GELU(),
            nn.Conv2d(inner, channels, 1),
            nn.Sigmoid(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.proj(x)


#: Logits per chunk of disparity slices in :meth:`DepthAwareDynamicConv.planar_aggregation`: about the
#: size of a last-level cache. At 1/8 of 384x1248 on a 32 MB L3, chunks of 24-48 MB took the aggregation
#: 0.55x of its unchunked CPU time at 1 thread and 0.63-0.70x of its wall time at 2; the whole block
#: 0.81x and 0.83x (benchmarks/results/model_cpu_attempts.md #24).
PLANAR_CHUNK_BYTES = 32 << 20


class DepthAwareDynamicConv(nn.Module):
    """Depth-aware Dynamic Cost Aggregation block on disparity slices (official ``DynamicConvBlock``).

    Args:
        volume_dim: Channels of a cost-volume slice (16 at 1/8, 32 at 1/16).
        context_dim: Channels of the fused texture/depth context at that scale (96 or 128).
        kernel_size: Large dynamic kernel (7). small_kernel: small dynamic kernel (5).
        heads: Attention heads per kernel (official: ``num_heads=2`` doubled to 4).
    """

    def __init__(
        self,
        volume_dim: int,
        context_dim: int,
        *,
        kernel_size: int = 7,
        small_kernel: int = 5,
        heads: int = 4,
        mlp_ratio: int = 4,
    ) -> None:
        super().__init__()
        fusion_dim = volume_dim + volume_dim // 2
        self.volume_dim = volume_dim
        self.kernel_size = kernel_size
        self.small_kernel = small_kernel
        self.heads = heads
        self.scale = (volume_dim // heads) ** -0.5
        #: Fast path (set by :func:`ggev.deploy.deploy`): kernel logits by re-associated products and a
        #: channels-first neighbourhood sum; equal to the default path up to float rounding.
        self.planar_attention = False
        # Parameters first: they precede the submodules in the official state-dict order.
        self.rpb1 = nn.Parameter(torch.zeros(heads, 2 * small_kernel - 1, 2 * small_kernel - 1))
        self.rpb2 = nn.Parameter(torch.zeros(heads, 2 * kernel_size - 1, 2 * kernel_size - 1))
        self.feat_att = nn.Sequential(
            nn.Conv2d(context_dim, context_dim // 2, 1, bias=False),
            nn.BatchNorm2d(context_dim // 2),
            nn.Conv2d(context_dim // 2, volume_dim // 2, 1),
        )
        self.dwconv1 = ResidualDepthwiseConv(fusion_dim)
        self.norm1 = LayerNorm2d(fusion_dim)
        self.fusion = nn.Sequential(
            nn.Conv2d(fusion_dim, fusion_dim, 3, padding=1, groups=fusion_dim),
            nn.BatchNorm2d(fusion_dim),
            nn.GELU(),
            nn.Conv2d(fusion_dim, volume_dim, 1),
            GlobalResponseNorm(volume_dim),
        )
        self.weight_query = nn.Sequential(
            nn.Conv2d(volume_dim, fusion_dim // 2, 1, bias=False),
            nn.BatchNorm2d(fusion_dim // 2),
        )
        self.weight_key = nn.Sequential(
            nn.AdaptiveAvgPool2d(7),
            nn.Conv2d(volume_dim // 2, fusion_dim // 2, 1, bias=False),
            nn.BatchNorm2d(fusion_dim // 2),
        )
        self.weight_proj = nn.Conv2d(49, kernel_size**2 + small_kernel**2, 1)
        self.dyconv_proj = nn.Sequential(
            nn.Conv2d(volume_dim, volume_dim, 1, bias=False),
            nn.BatchNorm2d(volume_dim),
        )
        self.lepe = nn.Sequential(DilatedReparamConv(volume_dim, kernel_size), nn.BatchNorm2d(volume_dim))
        self.se_layer = SqueezeExcite(volume_dim)
        self.gate = nn.Sequential(
            nn.Conv2d(volume_dim, volume_dim, 1, bias=False),
            nn.BatchNorm2d(volume_dim),
            nn.SiLU(),
        )
        self.proj = nn.Sequential(nn.BatchNorm2d(volume_dim), nn.Conv2d(volume_dim, volume_dim, 1))
        self.dwconv2 = ResidualDepthwiseConv(volume_dim)
        self.norm2 = LayerNorm2d(volume_dim)
        self.mlp = nn.Sequential(
            nn.Conv2d(volume_dim, volume_dim * mlp_ratio, 1),
            nn.GELU(),
            ResidualDepthwiseConv(volume_dim * mlp_ratio),
            GlobalResponseNorm(volume_dim * mlp_ratio),
            nn.Conv2d(volume_dim * mlp_ratio, volume_dim, 1),
        )

    def kernel_logits(self, query: torch.Tensor, key: torch.Tensor) -> torch.Tensor:
        """Dynamic-kernel logits ``(N, heads, H, W, k^2 + K^2)`` from per-pixel queries and 7x7 pooled keys.

        Query-key products over the 49 pooled positions, then a 1x1 map of those 49 values to the
        taps of both kernels (official order: query . key first, then ``weight_proj``).
        """
        n, _, height, width = query.shape
        query = query.reshape(n, self.heads, -1, height * width)
        key = key.reshape(n, self.heads, -1, 49)
        products = torch.matmul(query.transpose(-1, -2), key)  # (N, heads, HW, 49)
        logits = self.weight_proj(products.permute(0, 3, 1, 2).contiguous())  # (N, taps, heads, HW)
        return logits.reshape(n, -1, self.heads, height, width).permute(0, 2, 3, 4, 1)

    def dynamic_aggregation(self, logits: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
        """Softmax the biased logits per kernel and take the neighbourhood weighted sums.

        ``values`` ``(N, C, H, W)`` splits as ``(m, heads, c)`` over channels, first half to the small
        kernel, second half to the large one; the result keeps that channel layout.
        """
        n, channels, height, width = values.shape
        small, large = self.small_kernel, self.kernel_size
        attn_small, attn_large = torch.split(logits, [small**2, large**2], dim=-1)
        attn_small = torch.softmax(attn_small + relative_position_bias(self.rpb1, height, width, small), dim=-1)
        attn_large = torch.softmax(attn_large + relative_position_bias(self.rpb2, height, width, large), dim=-1)
        per_head = channels // (2 * self.heads)
        values = values.reshape(n, 2, self.heads, per_head, height, width).permute(1, 0, 2, 4, 5, 3)
        out_small = neighborhood_weighted_sum(attn_small, values[0], small)
        out_large = neighborhood_weighted_sum(attn_large, values[1], large)
        out = torch.cat((out_small, out_large), dim=1)  # (N, 2*heads, H, W, c)
        return out.permute(0, 1, 4, 2, 3).reshape(n, channels, height, width)

    def planar_aggregation(self, query: torch.Tensor, key: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
        """:meth:`kernel_logits` + :meth:`dynamic_aggregation` re-associated for speed.

        ``weight_proj(q . k) = q . (weight_proj k)``: the 1x1 map is applied to the 49 pooled keys
        (``c x 49``) instead of every pixel's 49 products, and the logits come out channels-first
        ``(N, heads, taps, H, W)``, the layout :func:`neighborhood_weighted_sum_planar` reads.
        The slices go through in chunks of about :data:`PLANAR_CHUNK_BYTES` of logits (they are
        independent), so the softmax and the tap sums read logits that are still in the cache: at
        1/8 of 384x1248 the whole volume's logits are 141 MB.
        """
        n, _, height, width = query.shape
        small, large = self.small_kernel, self.kernel_size
        query = query.reshape(n, self.heads, -1, height * width)
        key = key.reshape(n, self.heads, -1, 49)
        projection = self.weight_proj.weight.flatten(1)  # (taps, 49)
        bias = self.weight_proj.bias
        channels = values.shape[1]
        values = values.reshape(n, 2, self.heads, channels // (2 * self.heads), height, width)
        out = torch.empty_like(values)
        kernels = []
        for taps, table, size in ((slice(0, small**2), self.rpb1, small), (slice(small**2, None), self.rpb2, large)):
            # One pass for both additive terms, shared by every slice: the 1x1 map's bias and the relative-position bias.
            additive = relative_position_bias(table, height, width, size).permute(0, 3, 1, 2) + bias[taps].view(-1, 1, 1)
            mapped_keys = torch.matmul(projection[taps], key.transpose(-1, -2))  # (N, heads, size^2, c)
            kernels.append((size, additive.contiguous(), mapped_keys))
        slice_bytes = self.heads * large * large * height * width * query.element_size()
        step = max(1, PLANAR_CHUNK_BYTES // max(1, slice_bytes))
        for first in range(0, n, step):
            chunk = slice(first, min(n, first + step))
            for half, (size, additive, mapped_keys) in enumerate(kernels):
                logits = torch.matmul(mapped_keys[chunk], query[chunk])
                logits = logits.view(-1, self.heads, size * size, height, width)
                logits += additive
                attention = torch.softmax(logits, dim=2)
                neighborhood_weighted_sum_planar(attention, values[chunk, half], size, out=out[chunk, half])
        return out.reshape(n, channels, height, width)

    def forward(self, volume: torch.Tensor, context: torch.Tensor, disparities: int) -> torch.Tensor:
        """Aggregate ``volume`` ``(B*D, C, H, W)`` (batch outer) guided by ``context`` ``(B, Cc, H, W)``."""
        channels = volume.shape[1]
        context = self.feat_att(context).repeat_interleave(disparities, dim=0)
        fused_in = self.norm1(self.dwconv1(torch.cat((volume, context), dim=1)))
        fused = self.fusion(fused_in)
        gate = self.gate(fused)
        local = self.lepe(fused)
        query, key = torch.split(fused_in, [channels, channels // 2], dim=1)
        query = self.weight_query(query) * self.scale
        key = self.weight_key(key)
        if self.planar_attention:
            x = self.planar_aggregation(query, key, fused)
        else:
            x = self.dynamic_aggregation(self.kernel_logits(query, key), fused)
        x = self.dyconv_proj(x) + local
        x = self.proj(gate * self.se_layer(x))
        x = self.norm2(self.dwconv2(x))
        return self.mlp(x)


class FeatureAttention(nn.Module):
    """Excite the cost volume with a sigmoid gate predicted from image features (official ``FeatureAtt``)."""

    def __init__(self, volume_channels: int, feature_channels: int) -> None:
        super().__init__()
        self.feat_att = nn.Sequential(
            ConvBN(feature_channels, feature_channels // 2, kernel_size=1, stride=1, padding=0),
            nn.Conv2d(feature_channels // 2, volume_channels, 1),
        )

    def forward(self, volume: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.feat_att(features)).unsqueeze(2) * volume


def _conv3d(in_channels: int, out_channels: int, kernel_size: int = 3, stride: int = 1) -> ConvBN:
    return ConvBN(in_channels, out_channels, dims=3, kernel_size=kernel_size, stride=stride, padding=kernel_size // 2)


class Hourglass(nn.Module):
    """3-D hourglass over the group-wise correlation volume with DDCA at 1/8 and 1/16 (official ``hourglass``).

    Input ``(B, C, D, H/4, W/4)``; features ``[96 @ 1/4, 96 @ 1/8, 128 @ 1/16]`` from Selective
    Channel Fusion. Output has the input's shape (the geometry encoding volume).
    """

    def __init__(self, channels: int = 8) -> None:
        super().__init__()
        self.feature_att_4 = FeatureAttention(channels, 96)
        self.conv1 = nn.Sequential(_conv3d(channels, 2 * channels, stride=2), _conv3d(2 * channels, 2 * channels))
        self.conv2 = nn.Sequential(_conv3d(2 * channels, 4 * channels, stride=2), _conv3d(4 * channels, 4 * channels))
        self.dynamicconv1 = DepthAwareDynamicConv(2 * channels, 96)
        self.dynamicconv2 = DepthAwareDynamicConv(4 * channels, 128)
        self.agg_1 = nn.Sequential(
            _conv3d(4 * channels, 2 * channels, kernel_size=1),
            _conv3d(2 * channels, 2 * channels),
            _conv3d(2 * channels, 2 * channels),
        )
        up = dict(dims=3, transposed=True, use_bn=False, relu=False, kernel_size=4, stride=2, padding=1)
        self.conv1_up = ConvBN(4 * channels, 2 * channels, **up)
        self.conv0_up = ConvBN(2 * channels, channels, **up)

    @staticmethod
    def _per_slice(block: DepthAwareDynamicConv, volume: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        """Run a DDCA block on every disparity slice of ``(B, C, D, H, W)``."""
        b, c, d, h, w = volume.shape
        slices = volume.permute(0, 2, 1, 3, 4).reshape(b * d, c, h, w)
        out = block(slices, context, d)
        return out.reshape(b, d, c, h, w).permute(0, 2, 1, 3, 4)

    def forward(self, volume: torch.Tensor, features: list[torch.Tensor]) -> torch.Tensor:
        x = self.feature_att_4(volume, features[0])
        conv1 = self._per_slice(self.dynamicconv1, self.conv1(x), features[1])
        x = self._per_slice(self.dynamicconv2, self.conv2(conv1), features[2])
        x = self.agg_1(torch.cat((self.conv1_up(x), conv1), dim=1))
        return self.conv0_up(x)
