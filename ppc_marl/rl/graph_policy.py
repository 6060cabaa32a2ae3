"""A permutation-invariant graph policy on the local observation (issue 24, item 2).

The observation of agent ``i`` (:mod:`ppc_marl.task.observation`) is its own fields,
then ``n_slots`` neighbour slots, each one edge of the tree as seen from ``i`` (a
``mask`` of 1 for a neighbour, 0 for padding). The slots are the edges of a graph
layer in the manner of GCBF+'s ``GNNLayer`` (Zhang, So, Garg, Fan, arXiv 2401.14554;
MIT REALM ``gcbfplus/nn/gnn.py``): a message per edge from one MLP shared by every slot,
an attention gate (an MLP to one logit, softmax over the agent's edges), then an update
MLP on the agent's own fields and the aggregate:

* message ``m_k = phi([own, slot_k])`` for every slot ``k`` (the mask left out);
* aggregate ``[sum_k softmax_k(g(m_k)) m_k, max_k m_k, sum_k m_k]`` over the slots with
  ``mask = 1`` only (padded slots are replaced by zeros before ``phi`` and take no part);
* features ``psi([own, aggregate])``.

So the output does not depend on the order of the slots, on what padded slots hold, or
on how many there are (``n_slots`` is read from each input's width): one network trained
on 4-agent trees runs on any tree whose degrees fit the env's slots.

:class:`GraphNet` is the plain torch module (usable from TorchRL / BenchMARL);
:class:`GraphFeaturesExtractor` wraps it as an SB3 ``BaseFeaturesExtractor``, so every
SB3 algorithm (and DAgger's fit) trains it unchanged with
``policy_kwargs=dict(features_extractor_class=GraphFeaturesExtractor)``, and a saved
``model.zip`` loads it by import path. ``ppc-marl train ALGO --net graph`` uses it.
"""

from __future__ import annotations

import torch
from torch import nn

from ..task.observation import OWN_SIZE, POSITION_FIELD, S_MASK, SLOT_SIZE, ObservationLayout

__all__ = [
    "GraphNet",
    "GraphFeaturesExtractor",
    "graph_policy_kwargs",
    "layout_for_size",
    "NETS",
]


def layout_for_size(size: int, observe_position: bool | None = None) -> ObservationLayout:
    """The :class:`ObservationLayout` of an observation vector of length ``size``.

    Parameters
    ----------
    size : int
        Observation length, ``own_size + n_slots * SLOT_SIZE``.
    observe_position : bool, optional
        Whether the own fields include the absolute position; inferred when None (the
        two own sizes differ by 3, which ``SLOT_SIZE`` does not divide).

    Returns
    -------
    ObservationLayout
        ``n_slots = (size - own_size) / SLOT_SIZE``; without the position first when
        inferred.

    Raises
    ------
    ValueError
        If no layout has that length.
    """
    options = (False, True) if observe_position is None else (bool(observe_position),)
    for pos in options:
        own = OWN_SIZE + (POSITION_FIELD[1] if pos else 0)
        if size >= own + SLOT_SIZE and (size - own) % SLOT_SIZE == 0:
            return ObservationLayout((size - own) // SLOT_SIZE, pos)
    raise ValueError(
        f"observation size {size} is not own_size ({OWN_SIZE} or {OWN_SIZE + 3} with "
        f"observe_position) + n_slots * {SLOT_SIZE} with n_slots >= 1"
    )


def _mlp(sizes: list[int], activation=nn.Tanh, last: bool = True) -> nn.Sequential:
    layers: list[nn.Module] = []
    for k in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[k], sizes[k + 1]))
        if last or k < len(sizes) - 2:
            layers.append(activation())
    return nn.Sequential(*layers)


class GraphNet(nn.Module):
    """Per-slot encoder, masked aggregation over the slots, head (module docstring).

    Parameters
    ----------
    observe_position : bool
        Whether the own fields include the absolute position (default False).
    hidden : int
        Width of the message ``m_k`` and of the hidden layers (default 64).
    features_dim : int
        Width of the output (default 64).
    activation : type of nn.Module
        Hidden activation (default ``nn.Tanh``).

    Raises
    ------
    ValueError
        If ``hidden`` or ``features_dim`` is not an integer >= 1.

    Notes
    -----
    Shapes: ``forward(obs)`` takes ``obs`` (..., own_size + n_slots * SLOT_SIZE) float,
    any ``n_slots >= 1``, and returns (..., features_dim).
    """

    def __init__(
        self,
        observe_position: bool = False,
        hidden: int = 64,
        features_dim: int = 64,
        activation=nn.Tanh,
    ) -> None:
        super().__init__()
        for name, v in (("hidden", hidden), ("features_dim", features_dim)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"GraphNet: {name} must be an integer >= 1, got {v!r}")
        self.own_size = OWN_SIZE + (POSITION_FIELD[1] if observe_position else 0)
        self.observe_position = bool(observe_position)
        slot_in = SLOT_SIZE - 1  # the mask is not a message input
        self.message = _mlp([self.own_size + slot_in, hidden, hidden], activation)
        self.gate = _mlp([hidden, hidden, 1], activation, last=False)
        self.head = _mlp([self.own_size + 3 * hidden, hidden, features_dim], activation)
        self.features_dim = features_dim
        keep = torch.ones(SLOT_SIZE, dtype=torch.bool)
        keep[S_MASK] = False
        self.register_buffer("_slot_columns", torch.nonzero(keep).flatten(), persistent=False)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Features of each observation: messages per slot, aggregated, then the head.

        Parameters
        ----------
        obs : torch.Tensor, shape (..., own_size + n_slots * SLOT_SIZE)
            Observations of any ``n_slots >= 1``; slots with ``mask = 0`` are ignored.

        Returns
        -------
        torch.Tensor, shape (..., features_dim)
            The head of the own fields with the attention-, max- and sum-aggregated
            messages (zeros for an agent without a present slot).

        Raises
        ------
        ValueError
            If the width is not ``own_size + n_slots * SLOT_SIZE``.
        """
        rest = obs.shape[-1] - self.own_size
        if rest < SLOT_SIZE or rest % SLOT_SIZE:
            raise ValueError(
                f"GraphNet: observation width {obs.shape[-1]} is not own_size "
                f"{self.own_size} + n_slots * {SLOT_SIZE}"
            )
        own = obs[..., : self.own_size]
        slots = obs[..., self.own_size :].unflatten(-1, (rest // SLOT_SIZE, SLOT_SIZE))
        present = slots[..., S_MASK] > 0.5  # (..., S)
        fields = slots.index_select(-1, self._slot_columns)
        fields = torch.where(present[..., None], fields, torch.zeros_like(fields))
        own_b = own.unsqueeze(-2).expand(*fields.shape[:-1], own.shape[-1])
        m = self.message(torch.cat([own_b, fields], dim=-1))  # (..., S, H)
        m = torch.where(present[..., None], m, torch.zeros_like(m))
        logit = self.gate(m).squeeze(-1)
        logit = torch.where(present, logit, torch.full_like(logit, float("-inf")))
        any_ = present.any(dim=-1, keepdim=True)
        weight = torch.softmax(torch.where(any_, logit, torch.zeros_like(logit)), dim=-1)
        weight = torch.where(present, weight, torch.zeros_like(weight))
        attn = (weight.unsqueeze(-1) * m).sum(dim=-2)
        low = torch.full_like(m, float("-inf"))
        top = torch.where(present[..., None], m, low).amax(dim=-2)
        top = torch.where(any_, top, torch.zeros_like(top))
        total = m.sum(dim=-2)
        return self.head(torch.cat([own, attn, top, total], dim=-1))


try:  # SB3 is a dependency of ppc_marl.rl; the plain module works without it
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
except ImportError:  # pragma: no cover
    BaseFeaturesExtractor = nn.Module  # type: ignore[misc,assignment]


class GraphFeaturesExtractor(BaseFeaturesExtractor):
    """:class:`GraphNet` as an SB3 features extractor.

    Parameters
    ----------
    observation_space : gymnasium.spaces.Box
        One agent's observation space (its length gives the layout,
        :func:`layout_for_size`).
    hidden, features_dim : int
        As :class:`GraphNet` (defaults 64, 64).
    observe_position : bool, optional
        As :func:`layout_for_size` (inferred when None).

    Raises
    ------
    ValueError
        If the space is not flat, or no observation layout has its length.
    """

    def __init__(
        self,
        observation_space,
        hidden: int = 64,
        features_dim: int = 64,
        observe_position: bool | None = None,
    ) -> None:
        shape = getattr(observation_space, "shape", None)
        if shape is None or len(shape) != 1:
            raise ValueError(f"GraphFeaturesExtractor needs a flat Box space, got {shape}")
        layout = layout_for_size(int(shape[0]), observe_position)
        super().__init__(observation_space, features_dim)
        self.layout = layout
        self.net = GraphNet(layout.observe_position, hidden, features_dim)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        """SB3 features extractor: :meth:`GraphNet.forward` of the observations.

        Parameters
        ----------
        observations : torch.Tensor, shape (batch, size)
            One agent's observations.

        Returns
        -------
        torch.Tensor, shape (batch, features_dim)
            Their features.
        """
        return self.net(observations)


#: Option names of ``--net`` and what they add to an SB3 model's ``policy_kwargs``.
NETS = ("mlp", "graph")


def graph_policy_kwargs(policy_kwargs: dict | None = None, **extractor) -> dict:
    """``policy_kwargs`` with the graph extractor (``extractor``: its keyword arguments).

    Parameters
    ----------
    policy_kwargs : dict, optional
        An SB3 model's ``policy_kwargs`` (not changed).
    **extractor
        ``hidden``, ``features_dim``, ``observe_position`` of
        :class:`GraphFeaturesExtractor`.

    Returns
    -------
    dict
        A copy of ``policy_kwargs`` with ``features_extractor_class`` and
        ``features_extractor_kwargs`` (``extractor`` merged over any given ones).

    Raises
    ------
    ValueError
        On an unknown extractor keyword, or ``policy_kwargs`` naming another extractor.
    """
    bad = sorted(set(extractor) - {"hidden", "features_dim", "observe_position"})
    if bad:
        raise ValueError(f"graph net: unknown options {bad}; valid: features_dim, hidden")
    out = dict(policy_kwargs or {})
    other = out.get("features_extractor_class")
    if other is not None and other is not GraphFeaturesExtractor:
        raise ValueError(f"--net graph: policy_kwargs already name the extractor {other!r}")
    out["features_extractor_class"] = GraphFeaturesExtractor
    out["features_extractor_kwargs"] = {**out.get("features_extractor_kwargs", {}), **extractor}
    return out
