"""Training of the PointNet + MLP models in PyTorch (CPU; the optional ``learn`` extra, ``torch==2.13.0``).

This is the only module that imports torch. :class:`TorchPointNetMLP` mirrors
:class:`p2popt.learn.model.PointNetMLP` layer for layer (``nn.Linear`` stores ``W^T``), and
:func:`to_numpy` exports a trained module to it, so inference needs NumPy only.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from p2popt.errors import BadInputError
from p2popt.learn.model import ACTIVATIONS, PointNetMLP

try:
    import torch
    from torch import nn
except ImportError as exc:  # pragma: no cover - optional dependency
    raise BadInputError("training needs PyTorch (CPU): pip install 'p2popt[learn]' (torch==2.13.0)") from exc

__all__ = ["TorchPointNetMLP", "TrainSettings", "from_numpy", "to_numpy", "train_binary"]

#: Default per-point layer sizes of the encoder.
ENCODER_SIZES = (64, 128, 256)
#: Default hidden sizes of the head (the method's MLP).
HEAD_SIZES = (256, 128)


def _act(name: str) -> nn.Module:
    return {"relu": nn.ReLU(), "silu": nn.SiLU(), "tanh": nn.Tanh(), "softplus": nn.Softplus()}[name]


class TorchPointNetMLP(nn.Module):
    """PyTorch twin of :class:`~p2popt.learn.model.PointNetMLP` (same layers, same order).

    Args:
        encoder_sizes: per-point layer sizes (ReLU after each), then a max over points.
        head_sizes: hidden sizes of the head.
        n_extra: number of extra (already standardised) inputs concatenated to the encoding.
        n_outputs: outputs (logits).
        activation: head hidden activation (:data:`~p2popt.learn.model.ACTIVATIONS`).
    """

    def __init__(
        self,
        encoder_sizes: Sequence[int] = ENCODER_SIZES,
        head_sizes: Sequence[int] = HEAD_SIZES,
        n_extra: int = 0,
        n_outputs: int = 1,
        activation: str = "relu",
    ) -> None:
        super().__init__()
        if activation not in ACTIVATIONS:
            raise BadInputError(f"unknown activation {activation!r}; valid: {', '.join(ACTIVATIONS)}")
        self.activation = activation
        self.n_extra = int(n_extra)
        dims = [3, *encoder_sizes]
        self.encoder = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:], strict=True))
        dims = [dims[-1] + self.n_extra, *head_sizes, n_outputs]
        self.head = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:], strict=True))
        self.act = _act(activation)

    def encode(self, cloud: torch.Tensor) -> torch.Tensor:
        """(b, n, 3) -> (b, e_m): shared per-point layers with ReLU, max over points."""
        x = cloud
        for lin in self.encoder:
            x = torch.relu(lin(x))
        return x.max(dim=-2).values

    def forward(self, cloud: torch.Tensor, extra: torch.Tensor | None = None) -> torch.Tensor:
        """Logits (b, outputs) of clouds (b, n, 3) and standardised extra inputs (b, k)."""
        z = self.encode(cloud)
        if self.n_extra:
            z = torch.cat([z, extra], dim=-1)
        for k, lin in enumerate(self.head):
            z = lin(z)
            if k < len(self.head) - 1:
                z = self.act(z)
        return z


def to_numpy(
    module: TorchPointNetMLP,
    extra_mean: np.ndarray | None = None,
    extra_std: np.ndarray | None = None,
    meta: dict | None = None,
) -> PointNetMLP:
    """Export a module's weights (as float64) to a :class:`~p2popt.learn.model.PointNetMLP`."""

    def layers(mods) -> tuple:
        return tuple(
            (lin.weight.detach().double().numpy().T.copy(), lin.bias.detach().double().numpy().copy()) for lin in mods
        )

    k = module.n_extra
    return PointNetMLP(
        encoder=layers(module.encoder),
        head=layers(module.head),
        activation=module.activation,
        extra_mean=np.zeros(k) if extra_mean is None else np.asarray(extra_mean, dtype=float),
        extra_std=np.ones(k) if extra_std is None else np.asarray(extra_std, dtype=float),
        meta=dict(meta or {}),
    )


def from_numpy(model: PointNetMLP) -> TorchPointNetMLP:
    """A float64 torch module with a :class:`~p2popt.learn.model.PointNetMLP`'s weights (to check an
    exported file against the framework, or to fine-tune it). Its extra inputs are the standardised ones.
    """
    enc = tuple(int(w.shape[1]) for w, _ in model.encoder)
    head = tuple(int(w.shape[1]) for w, _ in model.head[:-1])
    net = TorchPointNetMLP(enc, head, model.n_extra, model.n_outputs, model.activation).double()
    with torch.no_grad():
        for lin, (w, b) in zip([*net.encoder, *net.head], [*model.encoder, *model.head], strict=True):
            lin.weight.copy_(torch.from_numpy(np.ascontiguousarray(w.T)))
            lin.bias.copy_(torch.from_numpy(b))
    return net.eval()


@dataclass(frozen=True)
class TrainSettings:
    """Settings of :func:`train_binary`.

    Attributes:
        epochs: passes over the training objects.
        lr: Adam learning rate.
        weight_decay: Adam L2 weight decay.
        batch: objects per step.
        flip: augment with random sign flips of the canonical axes.
        seed: seed of initialisation, batching and augmentation.
        encoder_sizes: per-point layer sizes.
        head_sizes: head hidden sizes.
        activation: head activation.
        threads: torch CPU threads.
    """

    epochs: int = 200
    lr: float = 1e-3
    weight_decay: float = 1e-4
    batch: int = 32
    flip: bool = True
    seed: int = 0
    encoder_sizes: tuple[int, ...] = ENCODER_SIZES
    head_sizes: tuple[int, ...] = HEAD_SIZES
    activation: str = "relu"
    threads: int = 1


def train_binary(
    clouds: np.ndarray,
    targets: np.ndarray,
    weights: np.ndarray | None = None,
    settings: TrainSettings | None = None,
    meta: dict | None = None,
    epoch_progress: Callable[[int, dict[str, float]], None] | None = None,
    extra: np.ndarray | None = None,
    cloud_index: np.ndarray | None = None,
    validation: tuple | None = None,
    history: dict | None = None,
) -> tuple[PointNetMLP, list[float]]:
    """Train a one-logit PointNet + MLP classifier with weighted binary cross-entropy.

    Args:
        clouds: (m, r, n, 3) canonical clouds: ``r`` resamplings of each of ``m`` objects (each step
            draws one resampling per sample).
        targets: (s,) targets in [0, 1] (1: the positive class), one per sample.
        weights: (s,) non-negative loss weights (default: balance the two classes).
        settings: training settings.
        meta: stored in the exported model's ``meta``.
        epoch_progress: called as ``epoch_progress(epoch, {"loss": mean loss})`` after each epoch.
        extra: (s, k) extra inputs per sample (e.g. a plane and a posture); standardised with their
            mean and standard deviation, which the exported model stores.
        cloud_index: (s,) object of each sample (index into ``clouds``); default: sample i is object i.
        validation: ``(clouds, targets, extra, cloud_index)`` of held-out samples (as above; their
            first resampling, no flips): their mean unweighted cross-entropy is computed after every
            epoch and passed to ``epoch_progress`` as ``val_loss``.
        history: if given, ``history["loss"]`` and ``history["val_loss"]`` receive the per-epoch values.

    Returns:
        ``(model, losses)``: the exported NumPy model and the mean training loss of every epoch.
    """
    s = settings or TrainSettings()
    clouds = np.asarray(clouds, dtype=np.float32)
    y = np.asarray(targets, dtype=np.float32)
    if clouds.ndim != 4 or clouds.shape[-1] != 3 or len(y) < 1:
        raise BadInputError(f"clouds must be (m, r, n, 3) and targets non-empty, got {clouds.shape} and {y.shape}")
    idx_obj = np.arange(len(y)) if cloud_index is None else np.asarray(cloud_index, dtype=np.int64)
    if idx_obj.shape != y.shape or idx_obj.min() < 0 or idx_obj.max() >= len(clouds):
        raise BadInputError(
            f"clouds must be (m, r, n, 3) with one object index per target, got {clouds.shape} for {y.shape} targets"
        )
    k = 0 if extra is None else np.asarray(extra).shape[1]
    if extra is not None:
        extra = np.asarray(extra, dtype=float)
        if extra.shape != (len(y), k):
            raise BadInputError(f"extra must be (samples, k) = ({len(y)}, k), got {extra.shape}")
        mean, std = extra.mean(axis=0), extra.std(axis=0)
        std = np.where(std > 1e-12, std, 1.0)
        ut = torch.from_numpy(((extra - mean) / std).astype(np.float32))
    else:
        mean, std, ut = np.zeros(0), np.ones(0), None
    if weights is None:
        pos = float(np.sum(y >= 0.5))
        neg = float(len(y) - pos)
        weights = np.where(y >= 0.5, len(y) / (2.0 * max(pos, 1.0)), len(y) / (2.0 * max(neg, 1.0)))
    w = np.asarray(weights, dtype=np.float32)
    torch.set_num_threads(int(s.threads))
    gen = torch.Generator().manual_seed(int(s.seed))
    torch.manual_seed(int(s.seed))
    rng = np.random.default_rng(s.seed)
    net = TorchPointNetMLP(s.encoder_sizes, s.head_sizes, k, 1, s.activation)
    opt = torch.optim.Adam(net.parameters(), lr=s.lr, weight_decay=s.weight_decay)
    loss_fn = nn.BCEWithLogitsLoss(reduction="none")
    xt, yt, wt = torch.from_numpy(clouds), torch.from_numpy(y), torch.from_numpy(w)
    it = torch.from_numpy(idx_obj)
    n_s, r = len(y), clouds.shape[1]
    val = None
    if validation is not None:
        vc, vy, ve, vi = validation
        vx = torch.from_numpy(np.asarray(vc, dtype=np.float32)[np.asarray(vi, dtype=np.int64), 0])
        vu = None if ve is None else torch.from_numpy(((np.asarray(ve, dtype=float) - mean) / std).astype(np.float32))
        val = (vx, vu, torch.from_numpy(np.asarray(vy, dtype=np.float32)))
    losses: list[float] = []
    net.train()
    for epoch in range(int(s.epochs)):
        order = torch.randperm(n_s, generator=gen)
        total = 0.0
        for start in range(0, n_s, int(s.batch)):
            idx = order[start : start + int(s.batch)]
            pick = torch.from_numpy(rng.integers(0, r, len(idx)))
            x = xt[it[idx], pick]
            if s.flip:
                signs = torch.from_numpy(rng.choice([-1.0, 1.0], size=(len(idx), 1, 3)).astype(np.float32))
                x = x * signs
            logit = net(x, None if ut is None else ut[idx])[:, 0]
            loss = (loss_fn(logit, yt[idx]) * wt[idx]).sum() / wt[idx].sum().clamp_min(1e-12)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
        losses.append(total / n_s)
        values = {"loss": losses[-1]}
        if val is not None:
            net.eval()
            with torch.no_grad():
                values["val_loss"] = float(loss_fn(net(val[0], val[1])[:, 0], val[2]).mean())
            net.train()
        if history is not None:
            for key, v in values.items():
                history.setdefault(key, []).append(v)
        if epoch_progress is not None:
            epoch_progress(epoch, values)
    net.eval()
    return to_numpy(net, mean, std, meta=meta), losses
