"""Networks of a user's own, importable (a spawned training worker imports
them by name)."""

import torch
from torch import nn


def elu_network(num_states):
    """Another width, depth and activation than the built-in MLP."""
    return nn.Sequential(
        nn.Linear(num_states, 16), nn.ELU(), nn.Linear(16, 6), nn.Tanh()
    ).double()


class ResidualSoftsign(nn.Module):
    """Another architecture: a residual SiLU block, then softsign features."""

    def __init__(self, num_states, width=10, num_features=5):
        super().__init__()
        self.inner = nn.Linear(num_states, width)
        self.block = nn.Linear(width, width)
        self.outer = nn.Linear(width, num_features)

    def forward(self, x):
        h = nn.functional.silu(self.inner(x))
        h = h + nn.functional.silu(self.block(h))
        return nn.functional.softsign(self.outer(h))


def residual_softsign(num_states):
    return ResidualSoftsign(num_states).double()


class Unbounded(nn.Module):
    """Linear features, not bounded by 1: the layer must clip u^a."""

    def __init__(self, num_states):
        super().__init__()
        self.linear = nn.Linear(num_states, 3).double()
        with torch.no_grad():
            self.linear.weight.copy_(torch.linspace(-1, 1, 3 * num_states).view(3, -1))
            self.linear.bias.fill_(0.5)

    def forward(self, x):
        return 50.0 * self.linear(x)


def float32_network(num_states):
    return nn.Sequential(nn.Linear(num_states, 4), nn.Tanh())


def one_dimensional_output(num_states):
    """Returns one row per batch, flattened: not (B, n_2)."""
    return nn.Sequential(nn.Linear(num_states, 4), nn.Tanh(), nn.Flatten(0)).double()


def relu_times_2(num_states):
    """A ReLU layer, then linear features (no tanh), the weights ×2:
    features beyond ±1 that u^a's bound does not catch while K is small."""
    torch.manual_seed(0)
    network = nn.Sequential(nn.Linear(num_states, 8), nn.ReLU(), nn.Linear(8, 4))
    with torch.no_grad():
        for parameter in network.parameters():
            parameter.mul_(2.0)
    return network.double()
