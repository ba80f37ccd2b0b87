"""The HLC's networks (paper §IV: 4-layer fully connected actor and critic) and the fixed scaling
of the observation they see. Networks only: the learner that trains them is
``hexsandbox.learning.ddpg``, the policy file that stores them ``hexsandbox.controllers.learned``."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from hexsandbox.core.maps import LOW_HEIGHTS
from hexsandbox.core.obs import HEIGHT_MAP_SIZE, OBS_SIZE, OBS_SLICES

# Fixed observation scaling, so that the networks see values of order 1: the scale of each slice
# [1/unit]. Heights: low obstacles 0.1 m -> 0.2, tall ones 0.5-1.5 m -> 1-3. Feet: the reference
# stance reaches 0.8 m sideways -> 1. Goal: targets are up to ~8 m away -> 2. Phase 0/1 -> -1/+1.
OBS_SCALE_BY_SLICE: dict[str, tuple[float, float]] = {  # name -> (offset, scale)
    "height_map": (0.0, 1.0 / 0.5),
    "feet": (0.0, 1.0 / 0.8),
    "phase": (0.5, 2.0),
    "goal": (0.0, 1.0 / 4.0),
}


def obs_scaling() -> tuple[np.ndarray, np.ndarray]:
    """``(offset, scale)``, each ``(OBS_SIZE,)`` float32: the network sees ``(obs - offset) * scale``."""
    if set(OBS_SCALE_BY_SLICE) != set(OBS_SLICES):
        raise RuntimeError(
            f"obs scaling covers {sorted(OBS_SCALE_BY_SLICE)}, OBS_SLICES has {sorted(OBS_SLICES)}"
        )
    offset = np.zeros(OBS_SIZE, dtype=np.float32)
    scale = np.ones(OBS_SIZE, dtype=np.float32)
    for name, sl in OBS_SLICES.items():
        offset[sl], scale[sl] = OBS_SCALE_BY_SLICE[name]
    return offset, scale


LOW_KNEE = LOW_HEIGHTS[1]  # [m] the tallest low obstacle: the knee of ``low_gain``


def _scaling_buffers(module: nn.Module, offset: np.ndarray, scale: np.ndarray, low_gain: float) -> None:
    module.register_buffer("obs_offset", torch.as_tensor(offset, dtype=torch.float32))
    module.register_buffer("obs_scale", torch.as_tensor(scale, dtype=torch.float32))
    if low_gain > 0.0:  # only then, so that files from before the option load unchanged
        module.register_buffer("low_gain", torch.tensor(float(low_gain)))


def scaled(module: nn.Module, obs: torch.Tensor) -> torch.Tensor:
    """What the network of ``module`` sees of raw observations: with a ``low_gain`` buffer ``g``,
    each height-map cell ``h`` first becomes ``h + g min(h, LOW_KNEE)``; then ``(x - offset) * scale``."""
    low_gain = getattr(module, "low_gain", None)
    if low_gain is not None:
        hm = obs[:, OBS_SLICES["height_map"]]
        obs = torch.cat([hm + low_gain * hm.clamp(max=LOW_KNEE), obs[:, HEIGHT_MAP_SIZE:]], -1)
    return (obs - module.obs_offset) * module.obs_scale


def mlp(in_size: int, hidden: tuple[int, ...], out_size: int) -> nn.Sequential:
    """Fully connected ReLU network with ``len(hidden) + 1`` linear layers."""
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(in_size, width), nn.ReLU()]
        in_size = width
    layers.append(nn.Linear(in_size, out_size))
    return nn.Sequential(*layers)


class Actor(nn.Module):
    """Deterministic policy: raw observation ``(B, obs_size)`` -> action ``(B, act_size)`` in [-1, 1].

    The observation scaling is a fixed (non-learned) part of the network, kept as buffers
    (``obs_offset``, ``obs_scale`` and, if set, ``low_gain``: see :func:`scaled`) so that checkpoints
    carry it with the weights. In training mode the paper's Gaussian noise is added to input and
    output. Rules applied to its actions afterwards (the foothold correction) are not part of it:
    see ``hexsandbox.controllers.safety``.
    """

    def __init__(
        self,
        obs_size: int,
        act_size: int,
        hidden: tuple[int, ...],
        obs_offset: np.ndarray,
        obs_scale: np.ndarray,
        input_noise: float = 0.0,
        output_noise: float = 0.0,
        low_gain: float = 0.0,
    ) -> None:
        super().__init__()
        _scaling_buffers(self, obs_offset, obs_scale, low_gain)
        self.net = mlp(obs_size, hidden, act_size)
        self.input_noise = input_noise
        self.output_noise = output_noise

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if self.training and self.input_noise > 0.0:
            obs = obs + self.input_noise * torch.randn_like(obs)
        action = torch.tanh(self.net(scaled(self, obs)))
        if self.training and self.output_noise > 0.0:
            action = (action + self.output_noise * torch.randn_like(action)).clamp(-1.0, 1.0)
        return action


class Critic(nn.Module):
    """Action value: ``Q(obs (B, obs_size), action (B, act_size)) -> (B,)``."""

    def __init__(
        self,
        obs_size: int,
        act_size: int,
        hidden: tuple[int, ...],
        obs_offset: np.ndarray,
        obs_scale: np.ndarray,
        low_gain: float = 0.0,
    ) -> None:
        super().__init__()
        _scaling_buffers(self, obs_offset, obs_scale, low_gain)
        self.net = mlp(obs_size + act_size, hidden, 1)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        x = torch.cat([scaled(self, obs), action], dim=-1)
        return self.net(x).squeeze(-1)
