"""GGEV: the stages of the paper's Fig. 2 wired as in the official ``GGEVStereo``.

Left and right images go through the MobileNetV2 texture encoder and instance-norm stems; the
left image also through the frozen Depth Anything V2 branch. Selective Channel Fusion mixes the
two; a group-wise correlation volume of matching descriptors is aggregated by the DDCA hourglass
into the geometry encoding volume, whose soft-argmin gives the initial disparity; a selective
ConvGRU refines it, and context upsampling brings every estimate to full resolution.

Input convention (official): RGB float in 0..255, ``(B, 3, H, W)``, H and W multiples of 16 and
at least 112. Use :func:`ggev.predict` for other sizes and for reduced precision.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from ggev.aggregation import Hourglass
from ggev.config import GGEVConfig
from ggev.depth.model import IMAGENET_MEAN, IMAGENET_STD, DepthAnythingV2
from ggev.features import SelectiveChannelFusion, TextureEncoder
from ggev.layers import ConvBN, ConvIN, UpConcat, conv_in_block
from ggev.refinement import SpatialAttention, UpdateBlock
from ggev.upsample import FACTOR, context_upsample
from ggev.volume import GeometrySampler, disparity_regression, groupwise_correlation_volume

#: Input sizes must be multiples of this (1/16 features; patch-14 ViT after the x14/16 resize).
SIZE_MULTIPLE = 16
#: Smallest input side: the 7x7 dynamic kernel needs 7 pixels at 1/16 resolution.
MIN_SIZE = 112
#: Correlation groups of the cost volume.
VOLUME_GROUPS = 8
DEFAULT_ITERS = 8


@dataclass
class GGEVOutput:
    """Every estimate of one forward pass (the official training-mode outputs).

    Attributes:
        init_disp: ``(B, 1, H, W)`` upsampled initial disparity from the geometry encoding volume.
        disp_preds: One ``(B, 1, H, W)`` disparity per GRU iteration, in order; the last is the
            test-mode output.
        depth: ``(B, 1, H, W)`` relative depth of Depth Anything V2 (left image).
    """

    init_disp: torch.Tensor
    disp_preds: list[torch.Tensor] = field(default_factory=list)
    depth: torch.Tensor | None = None


class _Encoded(NamedTuple):
    depth: torch.Tensor | None
    fused: list[torch.Tensor]  # Selective Channel Fusion outputs of the left image (1/4, 1/8, 1/16)
    upsample_feature: torch.Tensor  # 32 channels at 1/2 guiding the context upsampling
    match_left: torch.Tensor
    match_right: torch.Tensor


def normalize_images(images: torch.Tensor) -> torch.Tensor:
    """ImageNet-normalise RGB in 0..255: ``(x / 255 - mean) / std`` per channel, for both branches.

    :func:`ggev.depth.normalize_image` without its ``.contiguous()``: the input's memory layout is
    kept, which decides the rounding of the convolutions downstream.
    """
    mean = torch.tensor(IMAGENET_MEAN, dtype=images.dtype, device=images.device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, dtype=images.dtype, device=images.device).view(1, 3, 1, 1)
    return ((images / 255.0) - mean) / std


def check_image_pair(left: torch.Tensor, right: torch.Tensor, *, network: str, package: str,
                     size_multiple: int, min_size: int) -> None:
    """Raise unless ``left``/``right`` are equal-sized ``(B, 3, H, W)`` floating tensors whose H and W are
    multiples of ``size_multiple`` and at least ``min_size`` (shared by GGEV and RT-IGEV)."""
    for name, image in (("left", left), ("right", right)):
        if not isinstance(image, torch.Tensor):
            raise TypeError(f"{name} image must be a torch.Tensor, got {type(image).__name__}")
        if image.ndim != 4 or image.shape[1] != 3:
            raise ValueError(f"{name} image must be (B, 3, H, W) RGB, got shape {tuple(image.shape)}")
        if not image.is_floating_point():
            raise ValueError(f"{name} image must be a floating tensor in 0..255, got {image.dtype}")
    if left.shape != right.shape:
        raise ValueError(f"left and right images differ in shape: {tuple(left.shape)} vs {tuple(right.shape)}")
    height, width = left.shape[-2:]
    if height % size_multiple or width % size_multiple or height < min_size or width < min_size:
        rule = (f"positive multiples of {size_multiple}" if min_size == size_multiple
                else f"multiples of {size_multiple} and at least {min_size}")
        raise ValueError(
            f"{network} needs H and W that are {rule}, got {height}x{width}; "
            f"pad with ggev.pad_to_multiple or use {package}.predict, which pads and unpads for you"
        )


def check_inputs(left: torch.Tensor, right: torch.Tensor) -> None:
    """Raise ``ValueError`` unless ``left``/``right`` are equal-sized ``(B, 3, H, W)`` floating tensors
    with H and W multiples of 16 and at least 112."""
    check_image_pair(left, right, network="GGEV", package="ggev", size_multiple=SIZE_MULTIPLE, min_size=MIN_SIZE)


class GGEV(nn.Module):
    """The GGEV stereo network (official ``GGEVStereo``), with the official state-dict layout.

    ``model(left, right, iters)`` returns the final ``(B, 1, H, W)`` disparity (official test mode);
    :meth:`forward_all` returns every estimate (official training-mode outputs).
    """

    #: Smallest padded input side (:func:`ggev.predict` checks it before padding).
    min_size = MIN_SIZE
    #: H and W must be multiples of this (a padding multiple must be one too).
    size_multiple = SIZE_MULTIPLE

    def __init__(self, config: GGEVConfig | None = None) -> None:
        super().__init__()
        self.config = config = config if config is not None else GGEVConfig()
        self.depth_anything = DepthAnythingV2(config.encoder)  # frozen (requires_grad=False) by construction
        self.feature = TextureEncoder()
        self.stem_2 = conv_in_block(3, 32, stride=2)
        self.stem_4 = conv_in_block(32, 48, stride=2)
        self.feat_fusion = SelectiveChannelFusion(config.mono_dim)
        self.upsample_feature = nn.Conv2d(64, 32, 1)
        self.desc = nn.Sequential(ConvIN(96, 96, kernel_size=3, padding=1, stride=1), nn.Conv2d(96, 96, 1, bias=False))
        self.cost_agg = Hourglass(VOLUME_GROUPS)
        self.classifier = nn.Conv3d(VOLUME_GROUPS, 1, 3, 1, 1, bias=False)
        # Upsampling weights of the initial disparity (instance norm) ...
        self.spx = nn.Sequential(nn.ConvTranspose2d(64, 9, kernel_size=4, stride=2, padding=1))
        self.spx_2 = UpConcat(24, 32, norm="instance")
        self.spx_4 = conv_in_block(96, 24, stride=1)
        # ... and of every GRU estimate (batch norm).
        self.spx_2_gru = UpConcat(32, 32, norm="batch")
        self.spx_gru = nn.Sequential(nn.ConvTranspose2d(64, 9, kernel_size=4, stride=2, padding=1))
        self.update_block = UpdateBlock(config.hidden_dim, config.geometry_channels)
        self.hnet = nn.Sequential(
            ConvBN(96, config.hidden_dim, kernel_size=3, stride=1, padding=1),
            nn.Conv2d(config.hidden_dim, config.hidden_dim, 3, 1, 1, bias=False),
        )
        self.sam = SpatialAttention()
        #: Cost-volume builder; :func:`ggev.deploy.deploy` swaps in an equivalent faster one.
        self.build_volume = groupwise_correlation_volume
        #: Geometry lookup of the GRU loop; deploy swaps in an equivalent faster one.
        self.geometry_sampler = GeometrySampler
        #: Skip the upsampling features of GRU steps that are not upsampled (set by deploy; exact).
        self.skip_unused_masks = False
        #: Keep freed CPU memory in the heap during forwards (set by deploy; :mod:`ggev.heap`).
        self.retain_heap = False
        self.deployed = False

    def train(self, mode: bool = True) -> "GGEV":
        """Set training mode; the Depth Anything V2 branch always stays frozen in eval mode."""
        if mode and getattr(self, "deployed", False):
            raise RuntimeError("a deployed GGEV (BatchNorms folded) is inference-only; load a fresh model to train")
        super().train(mode)
        self.depth_anything.eval()
        return self

    # -- stages -----------------------------------------------------------------------------------

    def encode(self, left: torch.Tensor, right: torch.Tensor, *, with_depth: bool = True) -> _Encoded:
        """Features of both images: depth branch (left), texture encoder, stems, fusion, descriptors.

        ``with_depth=False`` skips the depth map itself (test mode never reads it); ``depth`` is then None.
        """
        left = normalize_images(left)
        right = normalize_images(right)
        batch = left.shape[0]
        depth, mono = self.depth_anything.infer(left, with_depth=with_depth)  # runs without gradients
        images = torch.cat((left, right), dim=0)
        texture = self.feature(images)
        stem_2 = self.stem_2(images)
        stem_4 = self.stem_4(stem_2)
        quarter = torch.cat((texture[0], stem_4), dim=1)  # 48 texture + 48 stem channels at 1/4
        fused = self.feat_fusion(mono[1:], [quarter[:batch], texture[1][:batch], texture[2][:batch]])
        upsample_feature = self.upsample_feature(torch.cat((stem_2[:batch], mono[0]), dim=1))
        match_left = self.desc(quarter[:batch])
        match_right = self.desc(quarter[batch:])
        return _Encoded(depth, fused, upsample_feature, match_left, match_right)

    def initial_disparity(self, encoded: _Encoded) -> tuple[torch.Tensor, torch.Tensor]:
        """Geometry encoding volume ``(B, 8, D, H/4, W/4)`` and its soft-argmin ``(B, 1, H/4, W/4)``."""
        volume = self.build_volume(
            encoded.match_left, encoded.match_right, self.config.volume_disparities, VOLUME_GROUPS
        )
        geometry = self.cost_agg(volume, encoded.fused)
        probability = F.softmax(self.classifier(geometry).squeeze(1), dim=1)
        return geometry, disparity_regression(probability)

    def upsample_initial(self, disparity: torch.Tensor, encoded: _Encoded) -> torch.Tensor:
        """Full-resolution initial disparity (instance-norm weight branch)."""
        x = self.spx_2(self.spx_4(encoded.fused[0]), encoded.upsample_feature)
        weights = F.softmax(self.spx(x), dim=1)
        return context_upsample(disparity * FACTOR, weights.float())

    def upsample_refined(self, disparity: torch.Tensor, mask_features: torch.Tensor, guide: torch.Tensor) -> torch.Tensor:
        """Full-resolution GRU estimate (batch-norm weight branch)."""
        weights = F.softmax(self.spx_gru(self.spx_2_gru(mask_features, guide)), dim=1)
        return context_upsample(disparity * FACTOR, weights)

    def refine(self, encoded: _Encoded, geometry: torch.Tensor, disparity: torch.Tensor, iters: int, every: bool):
        """Run ``iters`` GRU steps; yield the full-resolution estimate of each step (``every``) or the last."""
        fused_4 = encoded.fused[0]
        hidden = torch.tanh(self.hnet(fused_4))
        att = self.sam(fused_4)
        sampler = self.geometry_sampler(geometry.float(), self.config.corr_levels, self.config.corr_radius)
        for step in range(iters):
            upsampled = every or step == iters - 1
            disparity = disparity.detach()
            geometry_features = sampler(disparity)
            if self.skip_unused_masks:
                hidden, mask_features, delta = self.update_block(hidden, geometry_features, disparity, att, upsampled)
            else:
                hidden, mask_features, delta = self.update_block(hidden, geometry_features, disparity, att)
            disparity = disparity + delta
            if upsampled:
                yield self.upsample_refined(disparity, mask_features, encoded.upsample_feature)

    def deploy(self, *, channels_last: bool = False, winograd: bool = True, retain_heap: bool = True,
               onednn_linear: bool | None = None) -> "GGEV":
        """Switch to the fast inference form in place (see :func:`ggev.deploy.deploy`); returns ``self``."""
        from ggev.deploy import deploy

        return deploy(self, channels_last=channels_last, winograd=winograd, retain_heap=retain_heap,
                      onednn_linear=onednn_linear)

    def _prepare_memory(self, images: torch.Tensor) -> None:
        if self.retain_heap and images.device.type == "cpu":
            from ggev.heap import retain_freed_memory

            retain_freed_memory()

    # -- entry points -----------------------------------------------------------------------------

    def forward(self, left: torch.Tensor, right: torch.Tensor, iters: int = DEFAULT_ITERS) -> torch.Tensor:
        """Final full-resolution disparity ``(B, 1, H, W)`` after ``iters`` GRU steps (official test mode)."""
        check_inputs(left, right)
        _check_iters(iters)
        self._prepare_memory(left)
        encoded = self.encode(left, right, with_depth=False)
        geometry, disparity = self.initial_disparity(encoded)
        *_, final = self.refine(encoded, geometry, disparity, iters, every=False)
        return final

    def forward_all(self, left: torch.Tensor, right: torch.Tensor, iters: int = DEFAULT_ITERS) -> GGEVOutput:
        """Upsampled initial disparity, every iteration's disparity and the depth (official training mode)."""
        check_inputs(left, right)
        _check_iters(iters)
        self._prepare_memory(left)
        encoded = self.encode(left, right)
        geometry, disparity = self.initial_disparity(encoded)
        init_disp = self.upsample_initial(disparity, encoded)
        preds = list(self.refine(encoded, geometry, disparity, iters, every=True))
        return GGEVOutput(init_disp=init_disp, disp_preds=preds, depth=encoded.depth)


def _check_iters(iters: int) -> None:
    if not isinstance(iters, int) or isinstance(iters, bool) or iters < 1:
        raise ValueError(f"iters must be a positive integer, got {iters!r}")
