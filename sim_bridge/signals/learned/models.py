"""The Q networks: (batch, 12 movements, features) -> (batch, 4 phases).

- ``FrapNet`` (MPLight's): FRAP's phase competition. Each movement is embedded; a phase's demand
  is the sum of its movements' embeddings; every ordered pair of phases (p, q) is scored from the
  two demands and a learned embedding of how the pair relates (same axis or crossing axes), and
  Q(p) sums p's scores against every other phase.
- ``CoLightNet``: the observation embedded by an MLP, one graph-attention layer over the
  neighbourhood (the intersection itself here: no neighbours), then the Q head.
"""

from __future__ import annotations

import torch
from torch import nn

from sim_bridge.signals.core import GREEN_PHASES, N_MOVEMENTS, N_PHASES, PHASE_MOVEMENTS


def _phase_matrix() -> torch.Tensor:
    """(4, 12): 1 where the phase serves the movement."""
    m = torch.zeros(N_PHASES, N_MOVEMENTS)
    for p, movements in enumerate(PHASE_MOVEMENTS):
        m[p, list(movements)] = 1.0
    return m


def _pair_relations() -> torch.Tensor:
    """(4, 4) relation type of phase pairs: 0 same axis (NS straight vs NS left), 1 crossing axes."""
    axes = [arms for arms, _ in GREEN_PHASES]
    return torch.tensor([[0 if axes[p] == axes[q] else 1 for q in range(N_PHASES)] for p in range(N_PHASES)])


class FrapNet(nn.Module):
    def __init__(self, n_features: int, hidden: int = 16) -> None:
        super().__init__()
        self.embed = nn.Sequential(nn.Linear(n_features, hidden), nn.ReLU(),
                                   nn.Linear(hidden, hidden), nn.ReLU())
        self.pair = nn.Sequential(nn.Linear(2 * hidden, hidden), nn.ReLU())
        self.relation = nn.Embedding(2, hidden)
        self.score = nn.Linear(hidden, 1)
        self.register_buffer("phases", _phase_matrix())
        self.register_buffer("relations", _pair_relations())
        self.register_buffer("others", 1.0 - torch.eye(N_PHASES))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        e = self.embed(x)                                        # (B, 12, H)
        demand = torch.einsum("pm,bmh->bph", self.phases, e)     # (B, 4, H)
        b, p, h = demand.shape
        pairs = torch.cat([demand.unsqueeze(2).expand(b, p, p, h),
                           demand.unsqueeze(1).expand(b, p, p, h)], dim=-1)   # (B, 4, 4, 2H)
        competition = self.pair(pairs) * self.relation(self.relations)        # (B, 4, 4, H)
        scores = self.score(competition).squeeze(-1)                          # (B, 4, 4)
        return (scores * self.others).sum(dim=2)


class CoLightNet(nn.Module):
    def __init__(self, n_features: int, hidden: int = 32, heads: int = 4) -> None:
        super().__init__()
        self.embed = nn.Sequential(nn.Linear(N_MOVEMENTS * n_features, hidden), nn.ReLU(),
                                   nn.Linear(hidden, hidden), nn.ReLU())
        self.attention = nn.MultiheadAttention(hidden, heads, batch_first=True)
        self.head = nn.Sequential(nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, N_PHASES))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        own = self.embed(x.flatten(1)).unsqueeze(1)              # (B, 1, H): the intersection
        neighbourhood = own                                      # itself only: no neighbours
        mixed, _ = self.attention(own, neighbourhood, neighbourhood)
        return self.head(mixed.squeeze(1))


NETWORKS = {"mplight": FrapNet, "colight": CoLightNet}


def build_network(name: str, n_features: int) -> nn.Module:
    try:
        cls = NETWORKS[name]
    except KeyError:
        raise ValueError(f"no network for {name!r}: the learned controllers are "
                         f"{', '.join(NETWORKS)}") from None
    return cls(n_features)
