"""Neighbourhood-attention weighted sum: what NATTEN 0.17's ``na2d_av`` computes (dilation 1).

Each query pixel attends to a K x K window that is clamped inside the image (the window slides
back in at the borders instead of being zero-padded): on an axis of length L, the window of query
``i`` starts at ``min(max(i - K // 2, 0), L - K)``. Attention weights are ordered row-major over
that window. The relative-position bias of such a window is indexed by the key's offset from the
query, ``start + k - i + K - 1`` per axis, into a ``(2K - 1) x (2K - 1)`` table.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def window_starts(length: int, kernel_size: int, device: torch.device | None = None) -> torch.Tensor:
    """First index of each query's clamped window on an axis of ``length`` (NATTEN rule)."""
    if length < kernel_size:
        raise ValueError(f"neighbourhood attention needs an axis of at least {kernel_size} pixels, got {length}")
    index = torch.arange(length, device=device)
    return (index - kernel_size // 2).clamp(min=0, max=length - kernel_size)


def window_indices(length: int, kernel_size: int, device: torch.device | None = None) -> torch.Tensor:
    """``(length, K)`` key positions of every query's window on one axis."""
    starts = window_starts(length, kernel_size, device)
    return starts[:, None] + torch.arange(kernel_size, device=device)[None, :]


def neighborhood_weighted_sum(attention: torch.Tensor, value: torch.Tensor, kernel_size: int) -> torch.Tensor:
    """Sum of ``value`` over each query's clamped K x K window, weighted by ``attention``.

    Args:
        attention: ``(B, heads, H, W, K*K)`` weights, row-major over the window.
        value: ``(B, heads, H, W, C)``.
        kernel_size: K (odd), at most H and W.

    Returns:
        ``(B, heads, H, W, C)`` in the value dtype (the attention is cast to it, as NATTEN does).
    """
    batch, heads, height, width, channels = value.shape
    k = kernel_size
    if attention.shape != (batch, heads, height, width, k * k):
        raise ValueError(f"attention shape {tuple(attention.shape)} does not match value {tuple(value.shape)} and K={k}")
    attention = attention.to(value.dtype)
    rows = window_indices(height, k, value.device)  # (H, K)
    cols = window_indices(width, k, value.device)  # (W, K)
    out = None
    for kh in range(k):
        shifted_rows = value.index_select(2, rows[:, kh])  # (B, heads, H, W, C): row window tap kh
        taps = shifted_rows[:, :, :, cols]  # (B, heads, H, W, K, C): the K column taps of that row
        weights = attention[..., kh * k : (kh + 1) * k]  # (B, heads, H, W, K)
        term = (weights.unsqueeze(-1) * taps).sum(dim=-2)
        out = term if out is None else out + term
    return out


def relative_position_bias(table: torch.Tensor, height: int, width: int, kernel_size: int) -> torch.Tensor:
    """Per-query bias of each window tap, ``(heads, H, W, K*K)``, from a ``(heads, 2K-1, 2K-1)`` table."""
    k = kernel_size
    device = table.device
    offsets = torch.arange(k, device=device)
    row_index = (window_starts(height, k, device) - torch.arange(height, device=device) + k - 1)[:, None] + offsets
    col_index = (window_starts(width, k, device) - torch.arange(width, device=device) + k - 1)[:, None] + offsets
    # (H, K) x (W, K) -> (H, W, K, K) flat indices into the (2K-1)^2 table.
    flat = row_index[:, None, :, None] * (2 * k - 1) + col_index[None, :, None, :]
    return table.flatten(1)[:, flat.reshape(height, width, k * k)]


def neighborhood_weighted_sum_planar(attention: torch.Tensor, value: torch.Tensor, kernel_size: int,
                                     out: torch.Tensor | None = None) -> torch.Tensor:
    """:func:`neighborhood_weighted_sum` in a channels-first layout, for speed (same result up to rounding).

    Args:
        attention: ``(B, heads, K*K, H, W)``, taps row-major over the clamped window.
        value: ``(B, heads, C, H, W)``.
        out: optional ``(B, heads, C, H, W)`` tensor (any strides) that receives the sum.

    Returns:
        ``(B, heads, C, H, W)`` in the value dtype (``out`` when given).

    Tap ``(kh, kw)`` of every query is the value at ``(start_i + kh, start_j + kw)``. Along an axis,
    ``start_i + kh`` runs through ``kh .. kh + L - K`` with the first and last index repeated ``K // 2``
    extra times, so the whole tap plane is the slice ``value[kh : kh + H - K + 1, kw : kw + W - K + 1]``
    replicate-padded by ``K // 2``: one copy per tap, accumulated in place.
    """
    batch, heads, channels, height, width = value.shape
    k = kernel_size
    r = k // 2
    if attention.shape != (batch, heads, k * k, height, width):
        raise ValueError(f"attention shape {tuple(attention.shape)} does not match value {tuple(value.shape)} and K={k}")
    if height < k or width < k:
        raise ValueError(f"neighbourhood attention needs an axis of at least {k} pixels, got {height}x{width}")
    attention = attention.to(value.dtype)
    planes = value.reshape(batch * heads, channels, height, width)
    if out is None:
        out = torch.zeros_like(value)
    else:
        if out.shape != value.shape:
            raise ValueError(f"out shape {tuple(out.shape)} does not match value {tuple(value.shape)}")
        out.zero_()
    for kh in range(k):
        for kw in range(k):
            window = planes[:, :, kh : kh + height - k + 1, kw : kw + width - k + 1]
            tap = F.pad(window, (r, r, r, r), mode="replicate").view_as(value)
            out.addcmul_(tap, attention[:, :, kh * k + kw].unsqueeze(2))
    return out
