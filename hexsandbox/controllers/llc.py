"""The learned low-level controller (LLC, paper §V, SPEC §5).

One small network serves all six legs. Its input is ``[l1, l2, l3, dx, dy, dz]``: the actuator
lengths [m] and the foot error (waypoint minus foot) [m] **in the leg's own frame**. All six legs
are the same UP + 2-UPS mechanism in their own frame (``hexsandbox.core.robot.body_to_leg``), so the
map from (lengths, foot error) to actuator change is the same for every leg, which is why one
network serves all six. Its output is ``[dl1, dl2, dl3]`` [m], each in [-0.1, 0.1] (``0.1 tanh``).

Network: Linear(6,128)-ReLU-Linear(128,128)-ReLU-Linear(128,128)-ReLU-Linear(128,3), i.e. four
fully connected (linear) layers, the first three 128 wide, as the paper's "4 layer fully connected
network with each layer has a dimension of 128". A fixed input normalisation, stored with the
weights, comes first: lengths are centred on mid-stroke and divided by half the stroke, the foot
error is divided by ``ERROR_SCALE``.

Closed loop (:class:`LearnedLLC` in ``hexsandbox.controllers.leg.track``, the world's loop): per
tick every active leg's row goes through the network in one batched call, the world adds ``dl``
(clipped to the stroke), runs forward kinematics and repeats until the foot is within
``tolerance`` of its waypoint or ``max_ticks`` ticks have passed.

Forward pass per tick: torch float32 on one thread (default), or the same four matmuls in numpy
(``backend="numpy"``), both with the normalisation folded into the first layer. Measured with
``hexsandbox bench llc``: about 30 / 20 us at 6 rows and 250 / 225 us at 384 rows (torch /
numpy). Numpy's OpenBLAS cannot be held to one thread per call, though, and on a loaded machine
its second thread stalls a tick for milliseconds (seen: 16 ms at 384 rows), so torch, pinned to
one thread for the call, is the default. A 384-row tick is about 26 MFLOP, near what one core
does in 150 us, which is why the tick does not get much below 200 us on this hardware.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from hexsandbox.core.checkpoint import CheckpointError, load_checkpoint, require_shapes
from hexsandbox.core.paths import POLICY_DIR
from hexsandbox.core.robot import Robot

HIDDEN = 128  # width of the three hidden layers
DL_MAX = 0.1  # largest actuator change per tick [m] (paper: outputs in [-0.1, 0.1])
ERROR_SCALE = 0.05  # foot-error normalisation [m]: a typical stance waypoint move
DEFAULT_WEIGHTS = POLICY_DIR / "llc.pt"  # the shipped weights (HEXSANDBOX_POLICIES overrides the folder)
KIND = "llc"  # checkpoint format tag "hexsandbox.llc"

# Tensor names and shapes of a valid LLC checkpoint's state dict (6 -> 128 -> 128 -> 128 -> 3).
STATE_SHAPES: dict[str, tuple[int, ...]] = {
    "in_offset": (6,),
    "in_scale": (6,),
    "layers.0.weight": (HIDDEN, 6),
    "layers.0.bias": (HIDDEN,),
    "layers.2.weight": (HIDDEN, HIDDEN),
    "layers.2.bias": (HIDDEN,),
    "layers.4.weight": (HIDDEN, HIDDEN),
    "layers.4.bias": (HIDDEN,),
    "layers.6.weight": (3, HIDDEN),
    "layers.6.bias": (3,),
}


def input_normalisation(robot: Robot) -> tuple[np.ndarray, np.ndarray]:
    """Fixed offsets and scales ``(6,)``: ``x_norm = (x - offset) / scale`` maps each length's
    stroke onto [-1, 1] and a foot error of ``ERROR_SCALE`` onto 1."""
    offset = np.concatenate([robot.home + robot.stroke / 2, np.zeros(3)])
    scale = np.concatenate([np.full(3, robot.stroke / 2), np.full(3, ERROR_SCALE)])
    return offset, scale


class LLCNet(nn.Module):
    """The LLC network: ``(M, 6)`` rows ``[l1, l2, l3, dx, dy, dz]`` (leg frame, m) -> ``(M, 3)``
    actuator changes [m] in [-DL_MAX, DL_MAX]."""

    def __init__(self, in_offset: np.ndarray, in_scale: np.ndarray) -> None:
        super().__init__()
        self.register_buffer("in_offset", torch.as_tensor(in_offset, dtype=torch.float32))
        self.register_buffer("in_scale", torch.as_tensor(in_scale, dtype=torch.float32))
        self.layers = nn.Sequential(
            nn.Linear(6, HIDDEN),
            nn.ReLU(),
            nn.Linear(HIDDEN, HIDDEN),
            nn.ReLU(),
            nn.Linear(HIDDEN, HIDDEN),
            nn.ReLU(),
            nn.Linear(HIDDEN, 3),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return DL_MAX * torch.tanh(self.layers((x - self.in_offset) / self.in_scale))


class FoldedMLP:
    """The forward pass of :class:`LLCNet` with the normalisation folded into the first layer, as
    four plain matmuls in numpy or torch float32: the hot path of the closed loop, without the
    per-module overhead of ``nn.Sequential``."""

    def __init__(self, net: LLCNet) -> None:
        lin = [m for m in net.layers if isinstance(m, nn.Linear)]
        w = [m.weight.detach().double().numpy().T for m in lin]  # (in, out)
        b = [m.bias.detach().double().numpy() for m in lin]
        off = net.in_offset.double().numpy()
        scale = net.in_scale.double().numpy()
        # (x - off) / s @ W + b  ==  x @ (W / s[:, None]) + (b - (off / s) @ W)
        b[0] = b[0] - (off / scale) @ w[0]
        w[0] = w[0] / scale[:, None]
        self.weights = [np.ascontiguousarray(a, dtype=np.float32) for a in w]
        self.biases = [a.astype(np.float32) for a in b]
        self.weights_t = [torch.from_numpy(a) for a in self.weights]
        self.biases_t = [torch.from_numpy(a) for a in self.biases]

    def numpy(self, x: np.ndarray) -> np.ndarray:
        """``(M, 6)`` float32 -> ``(M, 3)`` float32 actuator changes [m]."""
        h = x
        for w, b in zip(self.weights[:-1], self.biases[:-1], strict=True):
            h = h @ w
            h += b
            np.maximum(h, 0.0, out=h)
        out = h @ self.weights[-1]
        out += self.biases[-1]
        return DL_MAX * np.tanh(out)

    def torch(self, x: np.ndarray) -> np.ndarray:
        """``(M, 6)`` float32 -> ``(M, 3)`` float32 actuator changes [m], on one torch thread."""
        # One thread for this small call: on a loaded machine a 2-thread pool waits for a core that
        # another process holds, and a 200 us tick becomes milliseconds.
        # No autograd context is needed: none of these tensors requires grad, so nothing is recorded.
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            h = torch.from_numpy(x)
            for w, b in zip(self.weights_t[:-1], self.biases_t[:-1], strict=True):
                h = torch.addmm(b, h, w).relu_()
            return torch.addmm(self.biases_t[-1], h, self.weights_t[-1]).tanh_().mul_(DL_MAX).numpy()
        finally:
            torch.set_num_threads(threads)


class LearnedLLC:
    """The learned leg controller (``LegController`` protocol of ``hexsandbox.controllers.leg``).

    Defaults: ``tolerance`` 2 mm, ``max_ticks`` 10. With the shipped network a gait waypoint is
    reached within 2 mm in one tick by most legs (1.24 ticks per leg per waypoint on held-out gait
    motions, never more than 2); a waypoint that needs an actuator to move more than ``DL_MAX``
    (the gait's 0.146 m lift) takes two, as one tick changes an actuator by at most 0.1 m. Ten ticks
    leave room for waypoints near the stroke and joint limits. ``backend``: ``"torch"`` (default)
    or ``"numpy"`` for the forward pass, see the module docstring.
    """

    name = "learned"

    def __init__(
        self, net: LLCNet, robot: Robot, tolerance: float = 0.002, max_ticks: int = 10, backend: str = "torch"
    ) -> None:
        if tolerance <= 0 or max_ticks < 1:
            raise ValueError(
                f"LearnedLLC: need tolerance > 0 and max_ticks >= 1, got {tolerance}, {max_ticks}"
            )
        if backend not in ("torch", "numpy"):
            raise ValueError(f"LearnedLLC: backend must be 'torch' or 'numpy', got {backend!r}")
        self.net = net.eval()
        self.robot = robot
        self.tolerance = tolerance
        self.max_ticks = max_ticks
        self.backend = backend
        self._mlp = FoldedMLP(net)

    def delta(self, lengths: np.ndarray, feet: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """Actuator changes ``(M, 3)`` [m] for lengths, feet and waypoints ``(M, 3)`` (leg frame)."""
        if lengths.shape != feet.shape or feet.shape != targets.shape or lengths.shape[-1:] != (3,):
            raise ValueError(
                f"LearnedLLC: lengths, feet, targets must share a shape (M, 3), got "
                f"{lengths.shape}, {feet.shape}, {targets.shape}"
            )
        x = np.empty((len(lengths), 6), dtype=np.float32)
        x[:, :3] = lengths
        np.subtract(targets, feet, out=x[:, 3:], casting="same_kind")
        out = self._mlp.numpy(x) if self.backend == "numpy" else self._mlp.torch(x)
        return out.astype(np.float64)

    def tick(self, lengths: np.ndarray, feet: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """New actuator lengths ``(M, 3)`` [m]; the caller clips them to the stroke."""
        return lengths + self.delta(lengths, feet, targets)


def load_llc(path: str | Path | None, robot: Robot, **controller_kwargs: float) -> LearnedLLC:
    """Load LLC weights strictly (``torch.load(weights_only=True)``, format, shapes, finite values)
    and wrap them in a :class:`LearnedLLC`. ``None`` means the shipped ``policies/llc.pt``.

    Raises :class:`hexsandbox.core.checkpoint.CheckpointError` naming the file and the problem.
    """
    path = DEFAULT_WEIGHTS if path is None else Path(path)
    ckpt = load_checkpoint(path, KIND)
    state = ckpt["state_dict"]
    require_shapes(path, state, STATE_SHAPES)
    if not bool((state["in_scale"] > 0).all()):
        raise CheckpointError(f"{path}: in_scale must be positive")
    net = LLCNet(state["in_offset"].numpy(), state["in_scale"].numpy())
    net.load_state_dict({k: v.float() for k, v in state.items()})
    return LearnedLLC(net, robot, **controller_kwargs)
