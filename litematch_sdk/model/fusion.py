"""Gated fusion of the two encoders (section 3.1, eqs. 7-8)."""
from __future__ import annotations

import torch
import torch.nn as nn


class GatedFusion(nn.Module):
    """F = X_out + lambda * sigmoid(psi_g([X_out, H])) * H, with lambda initialised to 0."""

    def __init__(self, dim: int):
        super().__init__()
        self.gate = nn.Conv2d(dim * 2, dim, 1)                  # psi_g, eq. 7
        self.lam = nn.Parameter(torch.zeros(1))                 # lambda, eq. 8

    def forward(self, x_out: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        g = torch.sigmoid(self.gate(torch.cat([x_out, h], dim=1)))
        return x_out + self.lam * g * h
