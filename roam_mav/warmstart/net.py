"""Actor and critic networks (torch, for training) and a numpy forward pass of the actor.

Actor: obs (29, normalized) -> hidden ReLU layers -> 4 outputs (normalized action); the
de-normalized output is a deviation from hover trim. Critic: [obs, action] (both normalized)
-> hidden ReLU layers -> Q. ReLU because the MPC's control law is piecewise affine.
"""

from __future__ import annotations

import numpy as np


def mlp(sizes, torch_nn):
    layers = []
    for i in range(len(sizes) - 1):
        layers.append(torch_nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(torch_nn.ReLU())
    return torch_nn.Sequential(*layers)


def make_actor(obs_dim: int, act_dim: int, hidden: tuple[int, ...]):
    import torch.nn as nn

    return mlp([obs_dim, *hidden, act_dim], nn)


def make_critic(obs_dim: int, act_dim: int, hidden: tuple[int, ...]):
    import torch.nn as nn

    return mlp([obs_dim + act_dim, *hidden, 1], nn)


def actor_layers(state_dict: dict) -> list[tuple[np.ndarray, np.ndarray]]:
    """[(W, b), ...] in float64 numpy from an actor's state dict (Sequential of Linear/ReLU)."""
    keys = sorted({k.rsplit(".", 1)[0] for k in state_dict}, key=lambda s: int(s))
    return [(np.asarray(state_dict[f"{k}.weight"], dtype=np.float64),
             np.asarray(state_dict[f"{k}.bias"], dtype=np.float64)) for k in keys]


def numpy_forward(layers, z: np.ndarray) -> np.ndarray:
    """The actor on normalized inputs z (..., obs_dim), numpy."""
    h = z
    for i, (W, b) in enumerate(layers):
        h = h @ W.T + b
        if i < len(layers) - 1:
            h = np.maximum(h, 0.0)
    return h
