"""Torch networks to use as Deep MPC's feature map, or to start one's own
from (``learning.network: "drake_deepmpc.learning.networks:<factory>"``).

Each factory takes n and returns a float64 ``torch.nn.Module`` mapping a
(B, n) batch of states to (B, n_2) features in [−1, 1], the bound the output
layer's projection relies on (docs/own_network.md).
"""

import math

import torch
from torch import nn


class FourierFeatures(nn.Module):
    """φ(x) = tanh(W [sin(B x + c); cos(B x + c)] + d): random Fourier
    features of x (B and c fixed, buffers), then a learned tanh layer.

    A disturbance that oscillates along the state space (the skid-steer's
    h + a·sin(ω x)) is a few of these features' weighted sum, where a ReLU
    network needs many kinks to follow it.

    Args:
        num_states: n.
        frequencies: Rows of B, each with its sine and cosine.
        scales: Per state, the standard deviation [rad per unit of the state]
            of B's column, e.g. ω for a lane position and 0 for a state h
            does not depend on.
        num_features: n_2, the tanh units.
        seed: Seeds B and c (torch's generator), so a checkpoint's constants
            are the same in every run.
    """

    def __init__(self, num_states, frequencies, scales, num_features, seed=0):
        super().__init__()
        generator = torch.Generator().manual_seed(seed)
        scales = torch.as_tensor(scales, dtype=torch.float64)
        B = torch.randn(frequencies, num_states, generator=generator).double()
        phase = 2 * math.pi * torch.rand(frequencies, generator=generator).double()
        self.register_buffer("projection", B * scales)
        self.register_buffer("phase", phase)
        self.output = nn.Linear(2 * frequencies, num_features).double()

    def forward(self, x):
        """φ(x) without its constant φ_0: the n_2 tanh features.

        Args:
            x: States (..., n), float64.
        """
        z = x @ self.projection.T + self.phase
        return torch.tanh(self.output(torch.cat([torch.sin(z), torch.cos(z)], -1)))


def skid_steer_fourier_features(num_states):
    """:class:`FourierFeatures` for the skid-steer's fast-varying h (the lane
    position x at up to 16 rad/m; y, θ, v and ω at 1 per unit), 24
    frequencies, n_2 = 8.

    Args:
        num_states: n (5 for the skid-steer).
    """
    return FourierFeatures(num_states, 24, [16.0, 1.0, 1.0, 1.0, 1.0], 8)
