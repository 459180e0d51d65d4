"""The Fourier high-pass B_h of eqs. 5-6: through torch.fft in torch, exact in plain ONNX ops in a graph.

Mask definition (see docs/architecture.md): for an unshifted FFT index k of a length-N axis the
frequency magnitude is |u| = min(k, N - k); a bin is *low* when 4 * |u| < N. A bin is removed
when it is low along both axes (the central rectangle |u| < W/4, |v| < H/4 of eq. 6). The mask
is symmetric, so the filtered image is real.

Because the low-pass rectangle is separable, lowpass(I) = A_H . I . A_W with A_N the real,
symmetric N x N circulant whose kernel is a Dirichlet kernel of the circular index distance;
highpass(I) = I - lowpass(I). A_N is built from the runtime shape with exact integer argument
reduction (Range, Sub, Where, Mod, ReduceSum), so H and W stay dynamic after export and no size
arithmetic passes through a float op (a bf16 runtime rounds integers above 256): only the reduced
ratio r / n inside each Sin and the tap count, the matrix's own entries, are float.
"""
from __future__ import annotations

import math

import torch


def _sin_pi_ratio(r: torch.Tensor, n_t: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """sin(pi * r / n) for integer r in [0, 2n), reduced exactly to an argument in [0, pi/2]."""
    negative = r >= n_t
    r = torch.where(negative, r - n_t, r)
    r = torch.where(2 * r > n_t, n_t - r, r)
    s = torch.sin(math.pi * (r.to(dtype) / n_t.to(dtype)))
    return torch.where(negative, -s, s)


def lowpass_matrix(n: int, like: torch.Tensor) -> torch.Tensor:
    """The (n, n) real circulant matrix of the 1-D rectangular low-pass |u| < n/4.

    A[i, j] = D((i - j) mod n) / n with the Dirichlet kernel D(t) = sin((2K+1) pi t / n) / sin(pi t / n),
    K the largest |u| with 4|u| < n. Arguments are reduced with integer arithmetic before the
    float sin, which keeps float32 entries accurate to ~1e-7 at any n.
    """
    idx = torch.arange(n, device=like.device, dtype=torch.int64)
    n_t = idx[-1:] + 1                                  # n as a tensor (keeps export symbolic)
    kept = (4 * idx < n_t).sum()                        # K + 1 = #{u >= 0 : 4u < n}, integer ops only
    taps = 2 * kept - 1                                 # number of kept frequencies, 2K + 1
    t = idx[:, None] - idx[None, :]
    t = torch.where(t < 0, t + n_t, t)                  # circular distance in [0, n)
    num = _sin_pi_ratio(torch.remainder(taps * t, 2 * n_t), n_t, like.dtype)
    den = _sin_pi_ratio(t, n_t, like.dtype)
    is_zero = t == 0
    kernel = torch.where(is_zero, taps.to(like.dtype), num / torch.where(is_zero, torch.ones_like(den), den))
    return kernel / n_t.to(like.dtype)


def exporting() -> bool:
    """Whether the model is being traced into a graph (torch.export, the ONNX exporters, jit)."""
    return torch.compiler.is_exporting() or torch.onnx.is_in_onnx_export() or torch.jit.is_tracing()


def highpass(image: torch.Tensor) -> torch.Tensor:
    """B_h filtering of eq. 5 for a (B, C, H, W) tensor: through torch.fft when run in torch
    (O(HW log HW)), in the matmul form `highpass_matmul` when traced into a graph (plain ops) and on
    the meta device, where the MAC count (`litematch_sdk.evaluation.bench.count_macs`) is the graph's."""
    return highpass_matmul(image) if exporting() or image.is_meta else highpass_fft(image)


def highpass_fft(image: torch.Tensor) -> torch.Tensor:
    """B_h through a real 2-D FFT of I - mean(I): the low rectangle's bins set to zero and back."""
    h, w = image.shape[-2], image.shape[-1]
    dtype = image.dtype if image.dtype in (torch.float32, torch.float64) else torch.float32
    centred = (image - image.mean(dim=(-2, -1), keepdim=True)).to(dtype)
    spec = torch.fft.rfft2(centred)
    k_h = torch.arange(h, device=image.device)
    k_w = torch.arange(w // 2 + 1, device=image.device)   # rfft's non-negative W frequencies
    removed = (4 * torch.minimum(k_h, h - k_h) < h)[:, None] & (4 * k_w < w)[None, :]
    return torch.fft.irfft2(spec.masked_fill(removed, 0), s=(h, w)).to(image.dtype)


def highpass_matmul(image: torch.Tensor) -> torch.Tensor:
    """B_h as J - A_H J A_W with J = I - mean(I), in plain ONNX-friendly ops (the exported form).

    The DC bin is in the removed rectangle, so subtracting the per-channel mean first changes
    nothing mathematically and halves the float32 rounding error (max |error| vs torch.fft on
    0..255 images: ~7e-5 at 64x128, ~2e-4 at 384x1248).
    """
    h, w = image.shape[-2], image.shape[-1]
    centred = image - image.mean(dim=(-2, -1), keepdim=True)
    low = torch.matmul(lowpass_matrix(h, image), torch.matmul(centred, lowpass_matrix(w, image)))
    return centred - low


def highpass_fft_reference(image: torch.Tensor) -> torch.Tensor:
    """The same filter through a complex float64 torch.fft, the reference the tests compare against."""
    h, w = image.shape[-2], image.shape[-1]

    def low_mask(n: int) -> torch.Tensor:
        k = torch.arange(n)
        return 4 * torch.minimum(k, n - k) < n

    removed = low_mask(h)[:, None] & low_mask(w)[None, :]
    spec = torch.fft.fft2(image.to(torch.float64))
    spec = spec.masked_fill(removed.to(spec.device), 0)
    return torch.fft.ifft2(spec).real.to(image.dtype)
