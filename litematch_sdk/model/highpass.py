"""The Fourier high-pass B_h of eqs. 5-6, exact and in plain ONNX-friendly ops.

Mask definition (see docs/architecture.md): for an unshifted FFT index k of a length-N axis the
frequency magnitude is |u| = min(k, N - k); a bin is *low* when 4 * |u| < N. A bin is removed
when it is low along both axes (the central rectangle |u| < W/4, |v| < H/4 of eq. 6). The mask
is symmetric, so the filtered image is real.

Because the low-pass rectangle is separable, lowpass(I) = A_H . I . A_W with A_N the real,
symmetric N x N circulant whose kernel is a Dirichlet kernel of the circular index distance;
highpass(I) = I - lowpass(I). A_N is built from the runtime shape with exact integer argument
reduction (Range, Sub, Where, Mod, Sin, Div), so H and W stay dynamic after export.
"""
from __future__ import annotations

import math

import torch


def lowpass_matrix(n: int, like: torch.Tensor) -> torch.Tensor:
    """The (n, n) real circulant matrix of the 1-D rectangular low-pass |u| < n/4."""
    idx = torch.arange(n, device=like.device, dtype=torch.int64)
    n_t = idx[-1:] + 1                                  # n as a tensor (keeps export symbolic)
    half_width = torch.div(n_t + 3, 4, rounding_mode="floor") - 1   # K: largest |u| with 4|u| < n
    taps = 2 * half_width + 1                           # number of kept frequencies, 2K + 1
    t = idx[:, None] - idx[None, :]
    t = torch.where(t < 0, t + n_t, t)                  # circular distance in [0, n)
    num_arg = torch.remainder(taps * t, 2 * n_t)        # exact reduction of (2K+1) t mod 2n
    n_f = n_t.to(like.dtype)
    num = torch.sin(math.pi * num_arg.to(like.dtype) / n_f)
    den = torch.sin(math.pi * t.to(like.dtype) / n_f)
    is_zero = t == 0
    kernel = torch.where(is_zero, taps.to(like.dtype), num / torch.where(is_zero, torch.ones_like(den), den))
    return kernel / n_f


def highpass(image: torch.Tensor) -> torch.Tensor:
    """B_h filtering of eq. 5 for a (B, C, H, W) tensor: I - A_H I A_W (separable form)."""
    h, w = image.shape[-2], image.shape[-1]
    a_h = lowpass_matrix(h, image)
    a_w = lowpass_matrix(w, image)
    low = torch.matmul(a_h, torch.matmul(image, a_w))
    return image - low


def highpass_fft_reference(image: torch.Tensor) -> torch.Tensor:
    """The same filter through torch.fft, kept as the reference the tests compare against."""
    h, w = image.shape[-2], image.shape[-1]

    def low_mask(n: int) -> torch.Tensor:
        k = torch.arange(n)
        return 4 * torch.minimum(k, n - k) < n

    removed = low_mask(h)[:, None] & low_mask(w)[None, :]
    spec = torch.fft.fft2(image.to(torch.float64))
    spec = spec.masked_fill(removed.to(spec.device), 0)
    return torch.fft.ifft2(spec).real.to(image.dtype)
