"""Feature vectors of the paper (section 3) and their normalisation.

For a push with motor command ``m`` (``[e_0, theta]``, 7-D), effector poses
``e_t`` and polyflap poses ``p_t`` (6-D each)::

    f_0 = [m, e_0, p_0]      f_t = [0, e_t, p_t]  (t >= 1)      target_t = p_{t+1}

Every block is normalised with statistics fitted on training data only: mean 0
/ std 1 as the paper says (``"standard"``), or scaled to ``[-1, 1]`` as the
authors' code does (``"minmax"``). The zeros of ``f_t`` are put in after
normalisation. The statistics are buffers of :class:`PushFeatures`, so they are
saved, copied and moved with the model.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import torch
from tensordict import TensorDictBase
from torch import nn

__all__ = ["FeatureLayout", "PushFeatures", "NormalizationKind", "trajectory_tensors"]

NormalizationKind = Literal["standard", "minmax"]
_BLOCKS = ("motor", "effector", "polyflap")


@dataclasses.dataclass(frozen=True)
class FeatureLayout:
    """Sizes of the feature blocks.

    Attributes:
        motor_dim: size of the motor command m (``[e_0, theta]``: 7).
        effector_dim: size of an effector pose e_t (6).
        polyflap_dim: size of a polyflap pose p_t, also the output size (6).

    Examples:
        >>> FeatureLayout().input_dim, FeatureLayout().output_dim
        (19, 6)
    """

    motor_dim: int = 7
    effector_dim: int = 6
    polyflap_dim: int = 6

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"FeatureLayout.{f.name} must be a positive int, got {v!r}")

    @property
    def input_dim(self) -> int:
        """Size of a feature vector f_t."""
        return self.motor_dim + self.effector_dim + self.polyflap_dim

    @property
    def output_dim(self) -> int:
        """Size of a target (the next polyflap pose)."""
        return self.polyflap_dim

    def to_dict(self) -> dict[str, int]:
        """The layout as a plain dict (for checkpoints)."""
        return dataclasses.asdict(self)


def _check_finite(name: str, x: torch.Tensor) -> None:
    if not torch.is_floating_point(x):
        raise ValueError(f"{name} must be a floating-point tensor, got dtype {x.dtype}")
    if not bool(torch.isfinite(x).all()):
        raise ValueError(f"{name} contains NaN or infinite values")


def trajectory_tensors(
    data: TensorDictBase,
    *,
    motor_key: str | tuple[str, ...] = ("next", "motor_command"),
    effector_key: str | tuple[str, ...] = ("next", "effector_pose"),
    polyflap_key: str | tuple[str, ...] = ("next", "polyflap_pose"),
    layout: FeatureLayout | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Reads ``(m [.., N, 7], e [.., N, T, 6], p [.., N, T, 6])`` from trajectories ``[.., N, T]``.

    The motor command is read at step 0 (it is constant along a push).

    Raises:
        ValueError: a key is missing, a tensor has the wrong shape, or holds NaN/inf.

    Examples:
        >>> from curio.world_models import make_synthetic_pushes
        >>> m, e, p = trajectory_tensors(make_synthetic_pushes(2, T=5))
        >>> m.shape, e.shape, p.shape
        (torch.Size([2, 7]), torch.Size([2, 5, 6]), torch.Size([2, 5, 6]))
    """
    layout = layout or FeatureLayout()
    if not isinstance(data, TensorDictBase):
        raise ValueError(f"data must be a TensorDict of trajectories [N, T], got {type(data).__name__}")
    if data.batch_dims < 2:
        raise ValueError(f"data must have batch dims [.., N, T] (at least 2), got batch_size {tuple(data.batch_size)}")
    out = []
    for key, dim, name in (
        (motor_key, layout.motor_dim, "motor command"),
        (effector_key, layout.effector_dim, "effector pose"),
        (polyflap_key, layout.polyflap_dim, "polyflap pose"),
    ):
        x = data.get(key, None)
        if x is None:
            raise ValueError(f"data has no {name} key {key!r}; its keys: {sorted(map(str, data.keys(True, True)))[:12]}")
        if x.shape[-1] != dim or x.dim() != data.batch_dims + 1:
            raise ValueError(f"data[{key!r}] must be [{', '.join(map(str, data.batch_size))}, {dim}], got {tuple(x.shape)}")
        _check_finite(f"data[{key!r}]", x)
        out.append(x)
    return out[0][..., 0, :], out[1], out[2]


class PushFeatures(nn.Module):
    """Builds (normalised) feature vectors and targets; holds the normalisation as buffers.

    Args:
        layout: block sizes.
        kind: ``"standard"`` (mean 0, std 1; the paper) or ``"minmax"`` (``[-1, 1]``; the code).
        num_models: ``None``, or ``M`` for a stack of ``M`` independent normalisations
            (one per cross-validation fold), every buffer with a leading ``[M]``.
        min_scale: a block dimension whose spread (std, or half range) is below this
            is scaled by ``min_scale`` instead (a constant feature stays 0).

    Examples:
        >>> from curio.world_models import make_synthetic_pushes
        >>> feats = PushFeatures().fit_data(make_synthetic_pushes(20, T=9))
        >>> x, y = feats.pairs(*trajectory_tensors(make_synthetic_pushes(3, T=9, seed=1)))
        >>> x.shape, y.shape
        (torch.Size([3, 8, 19]), torch.Size([3, 8, 6]))
        >>> bool((x[:, 1:, :7] == 0).all())
        True
    """

    def __init__(
        self,
        layout: FeatureLayout | None = None,
        kind: NormalizationKind = "standard",
        *,
        num_models: int | None = None,
        min_scale: float = 1e-2,
    ) -> None:
        super().__init__()
        if kind not in ("standard", "minmax"):
            raise ValueError(f"PushFeatures: kind must be 'standard' or 'minmax', got {kind!r}")
        if not min_scale > 0:
            raise ValueError(f"PushFeatures: min_scale must be > 0, got {min_scale!r}")
        self.layout = layout or FeatureLayout()
        self.kind = kind
        self.num_models = num_models
        self.min_scale = float(min_scale)
        lead = () if num_models is None else (num_models,)
        dims = {"motor": self.layout.motor_dim, "effector": self.layout.effector_dim, "polyflap": self.layout.polyflap_dim}
        for b in _BLOCKS:
            self.register_buffer(f"{b}_loc", torch.zeros(*lead, dims[b]))
            self.register_buffer(f"{b}_scale", torch.ones(*lead, dims[b]))
        self.register_buffer("fitted", torch.zeros(lead, dtype=torch.bool))

    def extra_repr(self) -> str:
        return f"kind={self.kind!r}, num_models={self.num_models}, fitted={bool(self.fitted.all())}"

    # ----------------------------------------------------------------- fitting
    def _stats(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        # x: [.., S, D], statistics over S
        if self.kind == "standard":
            loc = x.mean(-2)
            scale = x.std(-2, correction=0) if x.shape[-2] > 1 else torch.zeros_like(loc)
        else:
            hi, lo = x.amax(-2), x.amin(-2)
            loc, scale = (hi + lo) / 2, (hi - lo) / 2
        return loc, scale.clamp_min(self.min_scale)

    @torch.no_grad()
    def fit(self, motor: torch.Tensor, effector: torch.Tensor, polyflap: torch.Tensor) -> PushFeatures:
        """Fits the statistics on training sequences only.

        Args:
            motor: ``[(M,) N, motor_dim]``.
            effector: ``[(M,) N, T, effector_dim]``.
            polyflap: ``[(M,) N, T, polyflap_dim]``; all steps count, targets included.

        Returns:
            ``self``.
        """
        lead = 1 if self.num_models is not None else 0
        for name, x, nd in (("motor", motor, 2), ("effector", effector, 3), ("polyflap", polyflap, 3)):
            if x.dim() != nd + lead:
                raise ValueError(
                    f"PushFeatures.fit: {name} must have {nd + lead} dims "
                    f"({'[M, ' if lead else '['}N{', T' if nd == 3 else ''}, D]), got {tuple(x.shape)}"
                )
            if lead and x.shape[0] != self.num_models:
                raise ValueError(f"PushFeatures.fit: {name} must lead with num_models={self.num_models}, got {tuple(x.shape)}")
            _check_finite(f"PushFeatures.fit: {name}", x)
            if nd == 3:
                x = x.flatten(-3, -2)
            loc, scale = self._stats(x.to(getattr(self, f"{name}_loc").dtype))
            getattr(self, f"{name}_loc").copy_(loc)
            getattr(self, f"{name}_scale").copy_(scale)
        self.fitted.fill_(True)
        return self

    def fit_data(self, data: TensorDictBase, **keys: str | tuple[str, ...]) -> PushFeatures:
        """Fits on a TensorDict of training trajectories ``[(M,) N, T]`` (keys as :func:`trajectory_tensors`)."""
        return self.fit(*trajectory_tensors(data, layout=self.layout, **keys))

    def check_fitted(self) -> None:
        """Raises ``RuntimeError`` unless the statistics were fitted (or loaded)."""
        if not bool(self.fitted.all()):
            raise RuntimeError("PushFeatures: the normalisation is not fitted; call fit() on training data first")

    # ------------------------------------------------------------ transforms
    def _bc(self, buf: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        if self.num_models is None:
            return buf
        if x.dim() < 2 or x.shape[0] != self.num_models:
            raise ValueError(
                f"PushFeatures: with num_models={self.num_models} a tensor must lead with [{self.num_models}], "
                f"got {tuple(x.shape)}"
            )
        return buf.view(self.num_models, *([1] * (x.dim() - 2)), buf.shape[-1])

    def normalize(self, block: Literal["motor", "effector", "polyflap"], x: torch.Tensor) -> torch.Tensor:
        """``(x - loc) / scale`` for one block."""
        return (x - self._bc(getattr(self, f"{block}_loc"), x)) / self._bc(getattr(self, f"{block}_scale"), x)

    def denormalize(self, block: Literal["motor", "effector", "polyflap"], x: torch.Tensor) -> torch.Tensor:
        """``x * scale + loc`` for one block (e.g. predictions back to metres / radians)."""
        return x * self._bc(getattr(self, f"{block}_scale"), x) + self._bc(getattr(self, f"{block}_loc"), x)

    def inputs(
        self,
        motor: torch.Tensor,
        effector: torch.Tensor,
        polyflap: torch.Tensor,
        is_init: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Normalised feature vectors ``[.., L, input_dim]``.

        Args:
            motor: ``[.., motor_dim]`` (one per sequence) or ``[.., L, motor_dim]`` (per step).
            effector: ``[.., L, effector_dim]``.
            polyflap: ``[.., L, polyflap_dim]``.
            is_init: bool ``[.., L]``: steps that start a push and carry ``m``; by default step 0 only.
        """
        if motor.dim() == effector.dim() - 1:
            motor = motor.unsqueeze(-2).expand(*effector.shape[:-1], motor.shape[-1])
        m = self.normalize("motor", motor)
        if is_init is None:
            mask = torch.zeros(effector.shape[:-1], dtype=m.dtype, device=m.device)
            mask[..., 0] = 1
        else:
            mask = is_init.to(m.dtype)
        return torch.cat([m * mask.unsqueeze(-1), self.normalize("effector", effector), self.normalize("polyflap", polyflap)], -1)

    def pairs(
        self, motor: torch.Tensor, effector: torch.Tensor, polyflap: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Teacher-forced training pairs: inputs f_0..f_{T-2} and targets p_1..p_{T-1} (normalised)."""
        self.check_fitted()
        if effector.shape[-2] < 2:
            raise ValueError(f"PushFeatures.pairs: sequences need T >= 2 steps, got {tuple(effector.shape)}")
        x = self.inputs(motor, effector[..., :-1, :], polyflap[..., :-1, :])
        y = self.normalize("polyflap", polyflap[..., 1:, :])
        return x, y

    # ---------------------------------------------------------------- stacks
    def member(self, k: int) -> PushFeatures:
        """The normalisation of member ``k`` of a stack, as a single one."""
        if self.num_models is None:
            raise ValueError("PushFeatures.member: this normalisation is not a stack (num_models=None)")
        out = PushFeatures(self.layout, self.kind, min_scale=self.min_scale)
        out.load_state_dict({k_: v[k].clone() for k_, v in self.state_dict().items()})
        return out
