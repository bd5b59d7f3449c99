"""The LSTM world model as a TensorDict module (the paper's section 4).

:class:`LSTMWorldModel` reads the motor command, the effector pose and the
polyflap pose of each step, feeds the normalised features through a
:class:`~curio.world_models.PeepholeLSTM` and a linear layer, and writes the
predicted *next* polyflap pose (metres / radians). Its recurrent state is
carried like :class:`torchrl.modules.LSTMModule`'s: read from
``recurrent_state_h`` / ``recurrent_state_c`` (zeros when missing), written to
``("next", recurrent_state_h)`` / ``("next", recurrent_state_c)``, and reset
wherever ``is_init`` is True; ``is_init`` also marks the steps whose features
carry the motor command (``f_0``).
"""

from __future__ import annotations

import copy
import math
from typing import Any, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

from curio._checks import is_int
from ._backends import Backend, check_backend
from ._layer import PeepholeLSTM, lstm_rollout, sequence_sse
from ._features import FeatureLayout, NormalizationKind, PushFeatures, trajectory_tensors
from ._sse import sse_per_sequence

__all__ = ["LSTMWorldModel", "NestedKey"]

NestedKey = str | tuple[str, ...]


class _StackedLinear(nn.Module):
    """``y = x W^T + b`` for one model or a stack of ``M`` (weights ``[M, out, in]``)."""

    def __init__(self, in_features: int, out_features: int, num_models: int | None, dtype: torch.dtype | None = None,
                 device: torch.device | str | None = None):
        super().__init__()
        lead = () if num_models is None else (num_models,)
        self.num_models = num_models
        self.weight = nn.Parameter(torch.empty(*lead, out_features, in_features, dtype=dtype, device=device))
        self.bias = nn.Parameter(torch.empty(*lead, out_features, dtype=dtype, device=device))

    @torch.no_grad()
    def reset_parameters(self, init_range: float, generator: torch.Generator | None) -> None:
        for p in (self.weight, self.bias):
            if p.device.type != "meta":
                p.copy_((torch.rand(p.shape, generator=generator, dtype=p.dtype) * (2 * init_range) - init_range).to(p.device))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.num_models is None:
            return torch.nn.functional.linear(x, self.weight, self.bias)
        M = self.num_models
        shape = x.shape
        y = torch.baddbmm(self.bias.unsqueeze(1), x.reshape(M, -1, shape[-1]), self.weight.transpose(1, 2))
        return y.view(*shape[:-1], -1)


def _sse(prediction: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return sse_per_sequence(prediction, target)


def _key_ok(key: Any) -> bool:
    return (isinstance(key, str) and key != "") or (
        isinstance(key, tuple) and len(key) > 0 and all(isinstance(k, str) and k != "" for k in key)
    )


def _check_model_args(hidden_size, layout, peephole, normalization, num_models, init_range, compile, residual,
                      generator, device, default_recurrent_mode, keys: dict[str, Any]) -> None:
    """Raises a ``ValueError`` naming the first :class:`LSTMWorldModel` argument of the wrong type or range."""
    def positive_int(name: str, v: Any, optional: bool = False) -> None:
        if optional and v is None:
            return
        if not is_int(v) or v < 1:
            raise ValueError(f"LSTMWorldModel: {name} must be a positive int{' or None' if optional else ''}, got {v!r}")

    positive_int("hidden_size", hidden_size)
    positive_int("num_models", num_models, optional=True)
    if layout is not None and not isinstance(layout, FeatureLayout):
        raise ValueError(f"LSTMWorldModel: layout must be a FeatureLayout or None, got {type(layout).__name__}")
    for name, v in (("peephole", peephole), ("compile", compile), ("residual", residual), ("default_recurrent_mode", default_recurrent_mode)):
        if not isinstance(v, bool):
            raise ValueError(f"LSTMWorldModel: {name} must be a bool, got {v!r}")
    if normalization not in ("standard", "minmax"):
        raise ValueError(f"LSTMWorldModel: normalization must be 'standard' or 'minmax', got {normalization!r}")
    if isinstance(init_range, bool) or not isinstance(init_range, (int, float)) or not (math.isfinite(init_range) and init_range > 0):
        raise ValueError(f"LSTMWorldModel: init_range must be a finite number > 0, got {init_range!r}")
    if generator is not None and not isinstance(generator, torch.Generator):
        raise ValueError(f"LSTMWorldModel: generator must be a torch.Generator or None, got {type(generator).__name__}")
    if generator is not None and generator.device.type != "cpu":
        raise ValueError(f"LSTMWorldModel: generator must be a CPU generator (weights are drawn on the CPU), got {generator.device}")
    if device is not None:
        try:
            torch.device(device)
        except (RuntimeError, TypeError) as err:
            raise ValueError(f"LSTMWorldModel: device must be a torch.device or a device string like 'cpu' or 'cuda', got {device!r}") from err
    for name, key in keys.items():
        if not _key_ok(key):
            raise ValueError(f"LSTMWorldModel: {name} must be a non-empty string or tuple of strings, got {key!r}")


def _time_mask(shape: torch.Size, device: torch.device) -> torch.Tensor:
    mask = torch.zeros(shape, dtype=torch.bool, device=device)
    mask[..., 0] = True
    return mask


class LSTMWorldModel(TensorDictModuleBase):
    """Predicts the next polyflap pose of a push, step by step or over whole trajectories.

    Args:
        hidden_size: memory blocks of the LSTM (one cell each); the paper's 10.
        layout: feature block sizes (default: m 7-D, e 6-D, p 6-D).
        peephole: peephole connections (off: the layer is ``nn.LSTM``).
        normalization: ``"standard"`` (paper) or ``"minmax"`` (the authors' code).
        num_models: ``None`` for one model, or ``M`` for a stack of ``M``
            independent models (one per fold, or per region) run as one batched
            computation; their inputs then lead with ``[M]``.
        init_range: initial weights from ``U[-init_range, init_range]``.
        compile: run the torch backend's LSTM loop through ``torch.compile``.
        backend: ``"auto"`` (the native kernel for float32 CPU tensors where it is
            built, else PyTorch), ``"torch"`` (any device and dtype, ``torch.func``)
            or ``"native"`` (see :func:`curio.world_models.available_backends`).
        device: where the parameters and buffers live (``None``: the default device).
        residual: add the input pose ``p_t`` to the linear layer's output, so the
            layer predicts the change ``p_{t+1} - p_t`` (in normalised units); off,
            the layer predicts ``p_{t+1}`` itself, as in the paper.
        generator: random source of the initial weights.
        motor_key: the motor command ``[.., 7]`` (constant along a push).
        effector_key: effector pose e_t ``[.., 6]``.
        polyflap_key: polyflap pose p_t ``[.., 6]``.
        is_init_key: bool ``[.., 1]``, True at the first step of a push. Missing:
            the first step of each sequence in recurrent mode; in step mode, any
            step without a recurrent state.
        recurrent_state_h: key of the hidden state ``[.., H]`` (read at the root,
            written under ``"next"``).
        recurrent_state_c: key of the cell state ``[.., H]``.
        out_key: the predicted next polyflap pose ``[.., 6]``: at step t, p_{t+1}.
        default_recurrent_mode: process the last batch dim as time (whole
            trajectories) unless :func:`torchrl.modules.set_recurrent_mode` says otherwise.

    Examples:
        >>> from curio.world_models import make_synthetic_pushes
        >>> data = make_synthetic_pushes(8, T=11)
        >>> model = LSTMWorldModel(generator=torch.Generator().manual_seed(0))
        >>> model.fit_normalization(data)
        >>> out = model(data.clone())
        >>> out["next", "polyflap_pose_pred"].shape, out["next", "recurrent_state_h"].shape
        (torch.Size([8, 11, 6]), torch.Size([8, 11, 10]))
    """

    def __init__(
        self,
        hidden_size: int = 10,
        *,
        layout: FeatureLayout | None = None,
        peephole: bool = True,
        normalization: NormalizationKind = "standard",
        num_models: int | None = None,
        init_range: float = 0.1,
        compile: bool = False,
        residual: bool = False,
        backend: Backend = "auto",
        device: torch.device | str | None = None,
        generator: torch.Generator | None = None,
        motor_key: NestedKey = ("next", "motor_command"),
        effector_key: NestedKey = ("next", "effector_pose"),
        polyflap_key: NestedKey = ("next", "polyflap_pose"),
        is_init_key: NestedKey = "is_init",
        recurrent_state_h: NestedKey = "recurrent_state_h",
        recurrent_state_c: NestedKey = "recurrent_state_c",
        out_key: NestedKey = ("next", "polyflap_pose_pred"),
        default_recurrent_mode: bool = True,
    ) -> None:
        super().__init__()
        _check_model_args(hidden_size, layout, peephole, normalization, num_models, init_range, compile, residual,
                          generator, device, default_recurrent_mode,
                          {"motor_key": motor_key, "effector_key": effector_key, "polyflap_key": polyflap_key,
                           "is_init_key": is_init_key, "recurrent_state_h": recurrent_state_h,
                           "recurrent_state_c": recurrent_state_c, "out_key": out_key})
        check_backend(backend, "LSTMWorldModel")
        self.layout = layout or FeatureLayout()
        self.hidden_size = hidden_size
        self.num_models = num_models
        self.init_range = init_range
        self.residual = residual
        self.features = PushFeatures(self.layout, normalization, num_models=num_models)
        self.lstm = PeepholeLSTM(
            self.layout.input_dim,
            hidden_size,
            peephole=peephole,
            num_models=num_models,
            init_range=init_range,
            compile=compile,
            backend=backend,
            generator=generator,
            device=device,
        )
        self.head = _StackedLinear(hidden_size, self.layout.output_dim, num_models, device=device)
        self.head.reset_parameters(init_range, generator)
        if device is not None:
            self.features.to(device)
        self.motor_key, self.effector_key, self.polyflap_key = motor_key, effector_key, polyflap_key
        self.is_init_key = is_init_key
        self.recurrent_state_h, self.recurrent_state_c = recurrent_state_h, recurrent_state_c
        self.out_key = out_key
        self.default_recurrent_mode = default_recurrent_mode
        self.in_keys = [motor_key, effector_key, polyflap_key, is_init_key, recurrent_state_h, recurrent_state_c]
        self.out_keys = [out_key, ("next", recurrent_state_h), ("next", recurrent_state_c)]

    # ------------------------------------------------------------ configuration
    def config(self) -> dict[str, Any]:
        """Everything needed to rebuild this model (saved in checkpoints)."""

        def k(key: NestedKey) -> Any:
            return list(key) if isinstance(key, tuple) else key

        return {
            "hidden_size": self.hidden_size,
            "layout": self.layout.to_dict(),
            "peephole": self.lstm.peephole,
            "normalization": self.features.kind,
            "num_models": self.num_models,
            "init_range": self.init_range,
            "residual": self.residual,
            "backend": self.lstm.backend,
            "motor_key": k(self.motor_key),
            "effector_key": k(self.effector_key),
            "polyflap_key": k(self.polyflap_key),
            "is_init_key": k(self.is_init_key),
            "recurrent_state_h": k(self.recurrent_state_h),
            "recurrent_state_c": k(self.recurrent_state_c),
            "out_key": k(self.out_key),
            "default_recurrent_mode": self.default_recurrent_mode,
        }

    @classmethod
    def from_config(cls, config: dict[str, Any], **overrides: Any) -> LSTMWorldModel:
        """Builds an (untrained) model from :meth:`config`'s dict."""
        cfg = dict(config)
        cfg.update(overrides)
        cfg["layout"] = FeatureLayout(**cfg["layout"]) if isinstance(cfg.get("layout"), dict) else cfg.get("layout")
        for name in ("motor_key", "effector_key", "polyflap_key", "is_init_key", "recurrent_state_h", "recurrent_state_c", "out_key"):
            if isinstance(cfg.get(name), list):
                cfg[name] = tuple(cfg[name])
        return cls(**cfg)

    @property
    def device(self) -> torch.device:
        """The device of the model's parameters."""
        return self.lstm.weight_ih.device

    @property
    def backend(self) -> str:
        """The backend asked for (``"auto"``, ``"torch"`` or ``"native"``); set it to switch."""
        return self.lstm.backend

    @backend.setter
    def backend(self, value: str) -> None:
        self.lstm.backend = check_backend(value, "LSTMWorldModel.backend")

    @property
    def recurrent_mode(self) -> bool:
        """Whether the last batch dim is time (torchrl's ``set_recurrent_mode`` overrides the default)."""
        from torchrl.modules.tensordict_module.rnn import recurrent_mode

        mode = recurrent_mode()
        return self.default_recurrent_mode if mode is None else bool(mode)

    def make_tensordict_primer(self):
        """A :class:`torchrl.envs.TensorDictPrimer` declaring the recurrent state (as ``LSTMModule``'s)."""
        from torchrl.data import Unbounded
        from torchrl.envs import TensorDictPrimer

        if self.num_models is not None:
            raise ValueError("make_tensordict_primer: a stack of models (num_models set) has no single env state")
        H = self.hidden_size
        return TensorDictPrimer(
            {self.recurrent_state_h: Unbounded(shape=(H,)), self.recurrent_state_c: Unbounded(shape=(H,))},
            expand_specs=True,
        )

    # ------------------------------------------------------------------ stacks
    def member(self, k: int) -> LSTMWorldModel:
        """Member ``k`` of a stack, as an independent single model (weights and normalisation copied)."""
        if self.num_models is None:
            raise ValueError("LSTMWorldModel.member: this model is not a stack (num_models=None)")
        if not 0 <= k < self.num_models:
            raise ValueError(f"LSTMWorldModel.member: k must lie in [0, {self.num_models}), got {k}")
        out = LSTMWorldModel.from_config(self.config(), num_models=None, compile=self.lstm.compile,
                                         device=self.device).to(self.lstm.weight_ih.dtype)
        out.load_state_dict({name: v[k].clone() for name, v in self.state_dict().items()})
        return out

    def select(self, members: Sequence[int] | torch.Tensor) -> LSTMWorldModel:
        """The stack of some of this stack's members, in the order given (weights and normalisation copied).

        Args:
            members: distinct member indices in ``[0, num_models)``, at least one.

        Examples:
            >>> stack = LSTMWorldModel(num_models=4)
            >>> sub = stack.select([3, 1])
            >>> sub.num_models, bool((sub.lstm.weight_ih[0] == stack.lstm.weight_ih[3]).all())
            (2, True)
        """
        if self.num_models is None:
            raise ValueError("LSTMWorldModel.select: this model is not a stack (num_models=None)")
        idx = [int(k) for k in (members.tolist() if isinstance(members, torch.Tensor) else members)]
        if not idx or len(set(idx)) != len(idx) or not all(0 <= k < self.num_models for k in idx):
            raise ValueError(f"LSTMWorldModel.select: members must be distinct indices in [0, {self.num_models}), "
                             f"at least one, got {idx}")
        out = LSTMWorldModel.from_config(self.config(), num_models=len(idx), compile=self.lstm.compile,
                                         device=self.device).to(self.lstm.weight_ih.dtype)
        rows = torch.tensor(idx, device=self.device)
        out.load_state_dict({name: v.index_select(0, rows) for name, v in self.state_dict().items()})
        return out

    @classmethod
    def stack(cls, models: Sequence[LSTMWorldModel]) -> LSTMWorldModel:
        """Stacks single models with equal configs into one batched model (``num_models = len(models)``)."""
        if len(models) == 0:
            raise ValueError("LSTMWorldModel.stack: models must not be empty")
        cfg = models[0].config()
        for m in models:
            if not isinstance(m, LSTMWorldModel) or m.num_models is not None or m.config() != cfg:
                raise ValueError("LSTMWorldModel.stack: every model must be a single model with the same config")
        out = cls.from_config(cfg, num_models=len(models), device=models[0].device)
        states = [m.state_dict() for m in models]
        out.load_state_dict({k: torch.stack([s[k] for s in states]) for k in states[0]})
        return out

    def clone(self) -> LSTMWorldModel:
        """A deep copy (weights, normalisation, keys)."""
        return copy.deepcopy(self)

    # ------------------------------------------------------------ tensor API
    def fit_normalization(self, data: TensorDictBase) -> None:
        """Fits the feature normalisation on training trajectories ``[(M,) N, T]``."""
        self.features.fit(*self.trajectory_tensors(data))

    def trajectory_tensors(self, data: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(m, e, p)`` of trajectories ``[(M,) N, T]`` read with this model's keys."""
        m, e, p = trajectory_tensors(
            data, motor_key=self.motor_key, effector_key=self.effector_key, polyflap_key=self.polyflap_key, layout=self.layout
        )
        dev, dt = self.device, self.lstm.weight_ih.dtype
        return m.to(dev, dt), e.to(dev, dt), p.to(dev, dt)

    def forward_features(
        self,
        x: torch.Tensor,
        state: tuple[torch.Tensor, torch.Tensor] | None = None,
        is_init: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """Normalised features ``[(M,) B, L, 19]`` to normalised predictions ``[(M,) B, L, 6]``.

        The one forward of the model: :meth:`forward`, :meth:`sequence_sse_features`,
        :meth:`free_run_features` and everything built on them (training, errors,
        forecasts, ensembles) compute what this computes. A subclass that overrides it
        changes all of them; the fused kernels of the LSTM then step aside.
        """
        y, state = self.lstm(x, state, is_init, readout=(self.head.weight, self.head.bias))
        return self._residual(y, x), state

    def _own_forward(self) -> bool:
        """Whether :meth:`forward_features` is this class's LSTM (so that the fused paths compute the same)."""
        return type(self).forward_features is LSTMWorldModel.forward_features

    def _residual(self, y: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        if self.residual:
            y = y + x[..., self.layout.motor_dim + self.layout.effector_dim :]
        return y

    def sequence_sse_features(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Teacher-forced ``E_i = 1/(2L) sum_t sum_d (y' - y)^2`` of each sequence, in normalised units.

        Equal (up to rounding) to ``sse_per_sequence(self.forward_features(x)[0], y)``,
        and differentiable like it; where the native lane kernel runs, the
        predictions never leave it: the differences, their squares and the
        gradient of the error are all computed inside.

        Args:
            x: normalised features ``[(M,) B, L, 19]`` (a stack also takes ``[B, L, 19]``, shared).
            y: normalised targets ``[(M,) B, L, 6]`` (or ``[B, L, 6]``, shared).

        Returns:
            ``[(M,) B]``.

        Examples:
            >>> model = LSTMWorldModel(num_models=2)
            >>> x, y = torch.randn(2, 4, 9, 19), torch.randn(2, 4, 9, 6)
            >>> e = model.sequence_sse_features(x, y)
            >>> e.shape, torch.allclose(e, 0.5 * (model.forward_features(x)[0] - y).pow(2).sum((-1, -2)) / 9, atol=1e-6)
            (torch.Size([2, 4]), True)
        """
        self._check_tensors("sequence_sse_features", x=x, y=y)
        x, y, _ = self._shared(x, y, None)
        fused = self._fused_sse(x, y, None)
        if fused is not None:
            return fused
        pred, _ = self.forward_features(x)
        return _sse(pred, y)

    def free_run_sse_features(self, x_ctrl: torch.Tensor, p0: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """``E_i`` of each open-loop forecast: ``sse_per_sequence(self.free_run_features(x_ctrl, p0), y)``, fused as :meth:`sequence_sse_features`.

        Examples:
            >>> model = LSTMWorldModel()
            >>> x_ctrl, p0, y = torch.randn(4, 9, 13), torch.randn(4, 6), torch.randn(4, 9, 6)
            >>> e = model.free_run_sse_features(x_ctrl, p0, y)
            >>> e.shape, torch.allclose(e, 0.5 * (model.free_run_features(x_ctrl, p0) - y).pow(2).sum((-1, -2)) / 9, atol=1e-6)
            (torch.Size([4]), True)
        """
        self._check_tensors("free_run_sse_features", x_ctrl=x_ctrl, p0=p0, y=y)
        x_ctrl, y, p0 = self._shared(x_ctrl, y, p0)
        fused = self._fused_sse(x_ctrl, y, p0)
        if fused is not None:
            return fused
        return _sse(self.free_run_features(x_ctrl, p0), y)

    def _check_tensors(self, where: str, **tensors: Any) -> None:
        """A ``ValueError`` naming the first of ``tensors`` that is no tensor or not of the model's dtype and device."""
        dt, dev = self.lstm.weight_ih.dtype, self.device
        for name, t in tensors.items():
            if not isinstance(t, torch.Tensor):
                raise ValueError(f"LSTMWorldModel.{where}: {name} must be a torch.Tensor, got {type(t).__name__}")
            if t.dtype != dt or t.device != dev:
                raise ValueError(f"LSTMWorldModel.{where}: {name} must have the model's dtype and device ({dt}, {dev}), got {t.dtype} on {t.device}")

    def _shared(self, x: torch.Tensor, y: torch.Tensor, p0: torch.Tensor | None):
        """A stack's inputs with a batch shared by all models (``[B, ..]``) expanded to ``[M, B, ..]``."""
        M = self.num_models
        if M is None or x.dim() != 3:
            return x, y, p0
        x = x.unsqueeze(0).expand(M, *x.shape)
        y = y.unsqueeze(0).expand(M, *y.shape) if y.dim() == 3 else y
        p0 = p0.unsqueeze(0).expand(M, *p0.shape) if p0 is not None and p0.dim() == 2 else p0
        return x, y, p0

    def _fused_sse(self, x: torch.Tensor, y: torch.Tensor, p0: torch.Tensor | None) -> torch.Tensor | None:
        """:meth:`sequence_sse_features` (``p0`` None) or :meth:`free_run_sse_features` in the native lane kernel; ``None`` where it does not run."""
        squeeze = self.num_models is None
        M = 1 if squeeze else self.num_models
        P = self.layout.polyflap_dim
        k = self.layout.motor_dim + self.layout.effector_dim
        if not self._own_forward():
            return None  # a subclass's forward_features
        if not isinstance(x, torch.Tensor) or not isinstance(y, torch.Tensor) or (p0 is not None and not isinstance(p0, torch.Tensor)):
            return None  # the unfused path says what is wrong
        if squeeze:
            if x.dim() != 3 or (p0 is not None and p0.dim() != 2):
                return None
            x, y, p0 = x.unsqueeze(0), y.unsqueeze(0), None if p0 is None else p0.unsqueeze(0)
        width = k if p0 is not None else k + P
        if x.dim() != 4 or x.shape[0] != M or x.shape[-1] != width or y.shape != (*x.shape[:3], P):
            return None
        if p0 is not None and p0.shape != (*x.shape[:2], P):
            return None
        hw, hb = self.head.weight, self.head.bias
        if squeeze and not self.lstm.peephole:
            return None  # torch.lstm
        if self.lstm.resolve(x, y, p0, hw, hb) != "native":
            return None
        w_ih, w_hh, b, w_p = self.lstm.stacked_parameters()
        if squeeze:
            hw, hb = hw.unsqueeze(0), hb.unsqueeze(0)
        s = sequence_sse(x, w_ih, w_hh, b, w_p, (hw, hb), y, self.residual, p0)
        if s is None:
            return None
        e = s * (0.5 / y.shape[-2])
        return e[0] if squeeze else e

    def free_run_features(self, x_ctrl: torch.Tensor, p0: torch.Tensor) -> torch.Tensor:
        """Runs the model on its own predictions (open loop), in normalised units; differentiable.

        Args:
            x_ctrl: the motor and effector part of the features ``[(M,) B, L, 13]``
                (motor in the first step only, as :meth:`PushFeatures.inputs` builds it).
            p0: the normalised first pose ``[(M,) B, 6]``.

        Returns:
            the predicted normalised poses ``p^_1 .. p^_L``: ``[(M,) B, L, 6]``.

        Raises:
            ValueError: ``x_ctrl`` or ``p0`` of the wrong shape, dtype or device.
        """
        squeeze = self.num_models is None
        k = self.layout.motor_dim + self.layout.effector_dim
        P = self.layout.polyflap_dim
        self._check_tensors("free_run_features", x_ctrl=x_ctrl, p0=p0)
        lead = "" if squeeze else f"{self.num_models}, "
        for name, t in (("x_ctrl", x_ctrl), ("p0", p0)):
            if not isinstance(t, torch.Tensor):
                raise ValueError(f"LSTMWorldModel.free_run_features: {name} must be a torch.Tensor, got {type(t).__name__}")
        nd = 3 if squeeze else 4
        if x_ctrl.dim() != nd or x_ctrl.shape[-1] != k or (not squeeze and x_ctrl.shape[0] != self.num_models):
            raise ValueError(f"LSTMWorldModel.free_run_features: x_ctrl must be [{lead}B, L, {k}], got {tuple(x_ctrl.shape)}")
        if tuple(p0.shape) != (*x_ctrl.shape[:-2], P):
            raise ValueError(
                f"LSTMWorldModel.free_run_features: p0 must be [{lead}B, {P}] = {[*x_ctrl.shape[:-2], P]}, got {tuple(p0.shape)}"
            )
        if not self._own_forward():
            return self._free_run_by_steps(x_ctrl, p0)
        if squeeze:
            x_ctrl, p0 = x_ctrl.unsqueeze(0), p0.unsqueeze(0)
        w_ih, w_hh, b, w_p = self.lstm.stacked_parameters()
        hw, hb = self.head.weight, self.head.bias
        if squeeze:
            hw, hb = hw.unsqueeze(0), hb.unsqueeze(0)
        # without peepholes one model's step is torch.lstm_cell (the torch backend)
        backend = "torch" if self.lstm.compile or (squeeze and not self.lstm.peephole) else self.lstm.backend
        out = lstm_rollout(x_ctrl, p0, w_ih, w_hh, b, w_p, hw, hb, self.residual, backend=backend)
        return out[0] if squeeze else out

    def _free_run_by_steps(self, x_ctrl: torch.Tensor, p0: torch.Tensor) -> torch.Tensor:
        """:meth:`free_run_features` through :meth:`forward_features`, one step at a time."""
        state, pose, out = None, p0, []
        first = torch.ones(x_ctrl.shape[:-2] + (1,), dtype=torch.bool, device=x_ctrl.device)
        for t in range(x_ctrl.shape[-2]):
            x = torch.cat([x_ctrl[..., t : t + 1, :], pose.unsqueeze(-2)], -1)
            y, state = self.forward_features(x, state, first if t == 0 else torch.zeros_like(first))
            pose = y[..., 0, :]
            out.append(pose)
        return torch.stack(out, -2)

    def open_loop_pairs(
        self, data: TensorDictBase, effector_key: NestedKey | None = ("next", "effector_target")
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Open-loop ``(x_ctrl [(M,) N, T-1, 13], p0 [(M,) N, 6], targets [(M,) N, T-1, 6])``, normalised.

        ``x_ctrl`` holds the motor command (first step) and the effector pose read
        at ``effector_key`` (the commanded path, as :func:`open_loop_forecast` feeds
        it; ``None`` or a missing key: the model's measured effector key).
        """
        m, e, p = self.trajectory_tensors(data)
        if effector_key is not None:
            e = data.get(effector_key, e).to(e.device, e.dtype)
        if self.num_models is not None and data.batch_dims == 2:
            M = self.num_models
            m, e, p = (t.unsqueeze(0).expand(M, *t.shape) for t in (m, e, p))
        x, y = self.features.pairs(m, e, p)
        k = self.layout.motor_dim + self.layout.effector_dim
        return x[..., :k], x[..., 0, k:], y

    def training_pairs(self, data: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """Teacher-forced ``(inputs [(M,) N, T-1, 19], targets [(M,) N, T-1, 6])`` in normalised units."""
        m, e, p = self.trajectory_tensors(data)
        if self.num_models is not None and data.batch_dims == 2:
            M = self.num_models
            m, e, p = (t.unsqueeze(0).expand(M, *t.shape) for t in (m, e, p))
        return self.features.pairs(m, e, p)

    # ------------------------------------------------------------ TensorDict
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes ``out_key`` and the next recurrent state into ``tensordict``.

        In recurrent mode the last batch dim is time (``[.., T]``); otherwise each
        entry is one step. A stack of models needs a tensordict that leads with ``[M]``.
        """
        self.features.check_fitted()
        M = self.num_models
        td = tensordict
        if M is not None and (td.batch_dims < 1 or td.batch_size[0] != M):
            raise ValueError(f"LSTMWorldModel: a stack of {M} models needs a tensordict leading with [{M}], got {tuple(td.batch_size)}")
        lead = 0 if M is None else 1
        recurrent = self.recurrent_mode
        if recurrent and td.batch_dims - lead < 1:
            raise ValueError("LSTMWorldModel: recurrent mode needs a time dimension (the last batch dim)")
        shape = td.batch_size
        # flatten to [(M,) B, L]
        if recurrent:
            flat = td.reshape(*shape[:lead], -1, shape[-1]) if td.batch_dims - lead != 1 else td.unsqueeze(lead)
        else:
            flat = td.reshape(*shape[:lead], -1).unsqueeze(-1)
        motor = flat.get(self.motor_key)
        effector = flat.get(self.effector_key)
        polyflap = flat.get(self.polyflap_key)
        for name, x, d in (("motor", motor, self.layout.motor_dim), ("effector", effector, self.layout.effector_dim), ("polyflap", polyflap, self.layout.polyflap_dim)):
            if x.shape[-1] != d:
                raise ValueError(f"LSTMWorldModel: the {name} entry must have last dim {d}, got {tuple(x.shape)}")
        h0 = flat.get(self.recurrent_state_h, None)
        c0 = flat.get(self.recurrent_state_c, None)
        is_init = flat.get(self.is_init_key, None)
        if is_init is not None:
            is_init = is_init.reshape(flat.batch_size).bool()
        elif recurrent or h0 is None:
            is_init = _time_mask(flat.batch_size, motor.device)
            if not recurrent:
                is_init.fill_(True)
        else:
            is_init = torch.zeros(flat.batch_size, dtype=torch.bool, device=motor.device)
        state = None
        if h0 is not None and c0 is not None:
            state = (h0[..., 0, :], c0[..., 0, :])
        dev, dt = self.device, self.lstm.weight_ih.dtype
        motor, effector, polyflap = motor.to(dev, dt), effector.to(dev, dt), polyflap.to(dev, dt)
        is_init = is_init.to(dev)
        if state is not None:
            state = (state[0].to(dev, dt), state[1].to(dev, dt))
        x = self.features.inputs(motor, effector, polyflap, is_init)
        if not self._own_forward():
            # a subclass's forward_features gives the last state only: zeros before it (as torch.lstm's cell state below)
            y_norm, last = self.forward_features(x, state, is_init)
            hs, cs = (torch.cat([v.new_zeros(*y_norm.shape[:-2], y_norm.shape[-2] - 1, v.shape[-1]), v.unsqueeze(-2)], -2)
                      for v in last)
            y = self.features.denormalize("polyflap", y_norm)
        elif self.lstm.peephole or M is not None or (is_init.shape[-1] > 1 and bool(is_init[..., 1:].any())):
            hs, cs, _ = self.lstm(x, state, is_init, return_cells=True)
        else:
            # torch.lstm (cuDNN / MKL-DNN): the cell state of the last step only, zeros before it (as torchrl's LSTMModule)
            hs, (_, cn) = self.lstm(x, state, is_init)
            cs = torch.cat([torch.zeros_like(hs[..., :-1, :]), cn.unsqueeze(-2)], -2)
        if self._own_forward():
            y = self.features.denormalize("polyflap", self._residual(self.head(hs), x))
        out = flat.empty()
        out.set(self.out_key, y)
        out.set(("next", self.recurrent_state_h), hs)
        out.set(("next", self.recurrent_state_c), cs)
        out = out.reshape(shape)
        tensordict.update(out)
        return tensordict
