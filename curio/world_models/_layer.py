"""The LSTM layer of the world model: forget gates and peephole connections, on an explicit backend.

One memory block per hidden unit with one cell each, as in Gers, Schraudolph &
Schmidhuber (2002) and RNNLIB, the library the paper's code used. For a step
with input ``x_t`` and previous state ``(h_{t-1}, c_{t-1})``::

    a       = W_ih x_t + W_hh h_{t-1} + b            (gate order i, f, g, o as nn.LSTM)
    i_t     = sigmoid(a_i + w_ci * c_{t-1})          input gate peeps at c(t-1)
    f_t     = sigmoid(a_f + w_cf * c_{t-1})          forget gate peeps at c(t-1)
    c_t     = f_t * c_{t-1} + i_t * tanh(a_g)
    o_t     = sigmoid(a_o + w_co * c_t)              output gate peeps at c(t)
    h_t     = o_t * tanh(c_t)

With the peepholes switched off this is exactly :class:`torch.nn.LSTM` (one
layer, ``batch_first``; its two biases summed into one).

The functions here pick the backend (:mod:`curio.world_models._backends`) and
run the layer on it: :func:`lstm_layer` (whole sequences, optionally with a
fused linear readout), :func:`lstm_rollout` (the model fed its own
predictions), :func:`sequence_sse` (each sequence's squared error, fused into
the native kernel where it runs).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import nn

from curio._checks import is_int
from . import _native
from ._backends import Backend, check_backend, resolve_backend
from ._ops import lane_layer, seq_readout, seq_rollout, seq_scan
from ._reference import lstm_rollout_reference, lstm_scan, lstm_scan_bptt, torch_lstm

__all__ = ["PeepholeLSTM", "lstm_layer", "lstm_rollout", "sequence_sse"]


def _lanes_pay(batch: int) -> bool:
    """Whether ``batch`` sequences fill enough of a lane group for the lane kernel to beat the per-sequence one."""
    return 4 * batch >= _native.lane_count()


def _lanes(x: torch.Tensor) -> bool:
    return x.dtype == torch.float32 and _lanes_pay(x.shape[1])


def _shape_of(t: object) -> object:
    return tuple(t.shape) if isinstance(t, torch.Tensor) else type(t).__name__


def _c(t: torch.Tensor | None) -> torch.Tensor | None:
    return t.contiguous() if t is not None else None


def _apply_readout(out: torch.Tensor, readout: tuple[torch.Tensor, torch.Tensor] | None) -> torch.Tensor:
    """``weight h + bias`` of outputs ``[M, B, T, H]`` (weight ``[M, P, H]``); ``out`` without a readout."""
    if readout is None:
        return out
    w, b = readout
    return torch.matmul(out, w.transpose(1, 2).unsqueeze(1)) + b[:, None, None, :]


def lstm_layer(
    x: torch.Tensor,
    weight_ih: torch.Tensor,
    weight_hh: torch.Tensor,
    bias: torch.Tensor,
    weight_peephole: torch.Tensor | None,
    h: torch.Tensor,
    c: torch.Tensor,
    keep: torch.Tensor | None = None,
    readout: tuple[torch.Tensor, torch.Tensor] | None = None,
    *,
    backend: str = "native",
) -> tuple[torch.Tensor, ...]:
    """A stack of ``M`` peephole LSTMs over whole sequences on ``backend`` (``"torch"`` or ``"native"``).

    Arguments as :func:`lstm_scan`; ``readout = (weight [M, P, H], bias [M, P])``.
    Returns ``(hs, cs, hN, cN)``, or with a readout ``(ys, hN, cN)``.

    Examples:
        >>> M, B, T, I, H = 1, 2, 3, 4, 5
        >>> args = (torch.randn(M, B, T, I), torch.randn(M, 4 * H, I), torch.randn(M, 4 * H, H),
        ...     torch.randn(M, 4 * H), torch.randn(M, 3, H), torch.zeros(M, B, H), torch.zeros(M, B, H))
        >>> torch.allclose(lstm_layer(*args, backend="torch")[0], lstm_scan(*args)[0])
        True
    """
    if backend == "torch":
        out, cells, hn, cn = lstm_scan_bptt(x, weight_ih, weight_hh, bias, weight_peephole, h, c, keep)
        return (_apply_readout(out, readout), hn, cn) if readout is not None else (out, cells, hn, cn)
    w_ih, w_hh, b, w_p, h, c, keep = map(_c, (weight_ih, weight_hh, bias, weight_peephole, h, c, keep))
    if _lanes(x):
        if x.stride(-1) != 1:
            x = x.contiguous()
        if readout is not None:
            ys, hn, cn, _ = lane_layer(x, w_ih, b, w_hh, w_p, h, c, keep, _c(readout[0]), _c(readout[1]), None, False, None)
            return ys, hn, cn
        hs, cs, hn, cn, _ = lane_layer(x, w_ih, b, w_hh, w_p, h, c, keep, None, None, None, False, None)
        return hs, cs, hn, cn
    M, B, T, I = x.shape
    xp = torch.baddbmm(b.unsqueeze(1), x.reshape(M, B * T, I), w_ih.transpose(1, 2)).view(M, B, T, -1)
    hs, cs, _, _ = seq_scan(xp, w_hh, w_p, h, c, keep)
    if readout is not None:
        return _apply_readout(hs, readout), hs[:, :, -1], cs[:, :, -1]
    return hs, cs, hs[:, :, -1], cs[:, :, -1]


def lstm_rollout(
    x_ctrl: torch.Tensor,
    p0: torch.Tensor,
    weight_ih: torch.Tensor,
    weight_hh: torch.Tensor,
    bias: torch.Tensor,
    weight_peephole: torch.Tensor | None,
    head_weight: torch.Tensor,
    head_bias: torch.Tensor,
    residual: bool,
    *,
    backend: Backend = "auto",
) -> torch.Tensor:
    """Runs a stack of ``M`` peephole LSTMs + linear heads *free*: each step's pose input is the last prediction.

    The input of step t is ``[x_ctrl_t, p^_t]`` with ``p^_0 = p0`` and
    ``p^_{t+1} = W_out h_t + b_out (+ p^_t if residual)``; differentiable, used
    for the open-loop (multi-step) training loss.

    Args:
        x_ctrl: the non-pose part of the inputs ``[M, B, L, I - P]`` (motor, commanded effector).
        p0: the first pose input ``[M, B, P]``.
        weight_ih: ``[M, 4H, I]`` (its last ``P`` columns act on the pose).
        weight_hh: ``[M, 4H, H]``.
        bias: ``[M, 4H]``.
        weight_peephole: ``[M, 3, H]`` or ``None``.
        head_weight: ``[M, P, H]``.
        head_bias: ``[M, P]``.
        residual: the head predicts the change of the pose.
        backend: ``"auto"``, ``"torch"`` or ``"native"``.

    Returns:
        the predictions ``p^_1 .. p^_L``: ``[M, B, L, P]``.

    Raises:
        ValueError: an argument's shape, dtype or device does not fit the others.

    Examples:
        >>> M, B, L, H = 1, 2, 3, 5
        >>> lstm_rollout(torch.zeros(M, B, L, 13), torch.zeros(M, B, 6), torch.zeros(M, 4 * H, 19),
        ...     torch.zeros(M, 4 * H, H), torch.zeros(M, 4 * H), None, torch.zeros(M, 6, H),
        ...     torch.zeros(M, 6), True).shape
        torch.Size([1, 2, 3, 6])
    """
    check_backend(backend, "lstm_rollout")
    args = {"x_ctrl": x_ctrl, "p0": p0, "weight_ih": weight_ih, "weight_hh": weight_hh, "bias": bias,
            "weight_peephole": weight_peephole, "head_weight": head_weight, "head_bias": head_bias}
    for name, t in args.items():
        if t is not None and not isinstance(t, torch.Tensor):
            raise ValueError(f"lstm_rollout: {name} must be a torch.Tensor, got {type(t).__name__}")
    if x_ctrl.dim() != 4:
        raise ValueError(f"lstm_rollout: x_ctrl must be [M, B, L, I - P], got {tuple(x_ctrl.shape)}")
    M, B, L, Ic = x_ctrl.shape
    H = weight_hh.shape[-1]
    P = head_weight.shape[-2] if head_weight.dim() == 3 else -1
    expect = {"p0": (M, B, P), "weight_ih": (M, 4 * H, Ic + P), "weight_hh": (M, 4 * H, H), "bias": (M, 4 * H),
              "weight_peephole": (M, 3, H), "head_weight": (M, P, H), "head_bias": (M, P)}
    for name, shape in expect.items():
        t = args[name]
        if t is not None and tuple(t.shape) != shape:
            raise ValueError(f"lstm_rollout: {name} must have shape {shape} (from x_ctrl {tuple(x_ctrl.shape)} and "
                             f"head_weight {tuple(head_weight.shape)}), got {tuple(t.shape)}")
    for name, t in args.items():
        if t is not None and (t.dtype != x_ctrl.dtype or t.device != x_ctrl.device):
            raise ValueError(f"lstm_rollout: {name} must have x_ctrl's dtype and device ({x_ctrl.dtype}, {x_ctrl.device}), "
                             f"got {t.dtype} on {t.device}")
    which = resolve_backend(backend, list(args.values()), "lstm_rollout")
    if which == "torch":
        return lstm_rollout_reference(x_ctrl, p0, weight_ih, weight_hh, bias, weight_peephole, head_weight, head_bias, residual)
    w_ih, w_hh, b, w_p, w_o, b_o, p0 = map(_c, (weight_ih, weight_hh, bias, weight_peephole, head_weight, head_bias, p0))
    if _lanes(x_ctrl):
        if x_ctrl.stride(-1) != 1:
            x_ctrl = x_ctrl.contiguous()
        zeros = x_ctrl.new_zeros(M, B, H)
        ys, _, _, _ = lane_layer(x_ctrl, w_ih, b, w_hh, w_p, zeros, zeros, None, w_o, b_o, p0, residual, None)
        return ys
    xs_tm = torch.matmul(x_ctrl.permute(2, 0, 1, 3), w_ih[..., :Ic].transpose(1, 2)) + b.unsqueeze(1)
    w_rec = torch.cat([w_hh, w_ih[..., Ic:]], -1).contiguous()
    ps = seq_rollout(xs_tm.contiguous(), p0, w_rec, w_p, w_o, b_o, residual)[0]
    return ps.permute(1, 2, 0, 3)


def sequence_sse(
    x: torch.Tensor,
    weight_ih: torch.Tensor,
    weight_hh: torch.Tensor,
    bias: torch.Tensor,
    weight_peephole: torch.Tensor | None,
    readout: tuple[torch.Tensor, torch.Tensor],
    target: torch.Tensor,
    residual: bool,
    p0: torch.Tensor | None = None,
) -> torch.Tensor | None:
    """Each sequence's ``sum_t sum_d (y - target)^2`` computed inside the native lane kernel; ``None`` where it does not run.

    Teacher-forced (``p0`` None): ``x [M, B, T, I]``, ``y = w_o h + b_o`` (plus
    the last ``P`` inputs where ``residual``). Free running: ``x`` is the
    non-pose part ``[M, B, T, I - P]`` and ``p0 [M, B, P]`` the first pose, as
    :func:`lstm_rollout`. ``target [M, B, T, P]``. Returns ``[M, B]``. The
    caller has chosen the native backend; this returns ``None`` for float64,
    batches too small for the lanes and targets that need a gradient.
    """
    if not _lanes(x) or target.requires_grad or target.dtype != x.dtype or target.device != x.device:
        return None
    M, B = x.shape[:2]
    if x.stride(-1) != 1:
        x = x.contiguous()
    if target.stride(-1) != 1:
        target = target.contiguous()
    zeros = x.new_zeros(M, B, weight_hh.shape[-1])
    w_ih, w_hh, b, w_p, w_o, b_o, p0 = map(_c, (weight_ih, weight_hh, bias, weight_peephole, readout[0], readout[1], p0))
    err = lane_layer(x, w_ih, b, w_hh, w_p, zeros, zeros, None, w_o, b_o, p0, residual, target)[0]
    return err


_COMPILED: dict[str, Callable] = {}


def _compiled_scan() -> Callable:
    fn = _COMPILED.get("scan")
    if fn is None:
        fn = torch.compile(lstm_scan, dynamic=False)
        _COMPILED["scan"] = fn
    return fn


def _inspectable(t: torch.Tensor) -> bool:
    """Whether ``t``'s values may be read in Python (not while ``torch.compile`` traces, not under a ``torch.func`` transform, not a meta/fake tensor)."""
    return (
        not torch.compiler.is_compiling()
        and t.device.type != "meta"
        and not torch._C._functorch.is_functorch_wrapped_tensor(t)
        and not isinstance(t, torch._subclasses.FakeTensor)
    )


class PeepholeLSTM(nn.Module):
    """A one-layer LSTM with forget gates and (optional) peephole connections.

    Args:
        input_size: size of each input vector.
        hidden_size: number of memory blocks (one cell each); the paper's 10.
        peephole: include the peephole weights ``w_ci, w_cf, w_co``.
        num_models: ``None`` for one network, or ``M`` for a stack of ``M``
            independent networks whose parameters carry a leading ``[M]``.
        init_range: initial weights are drawn from ``U[-init_range, init_range]``
            (the paper's 0.1); ``None`` keeps PyTorch's ``U[-1/sqrt(H), 1/sqrt(H)]``.
        compile: run the torch backend's loop through ``torch.compile``.
        backend: ``"auto"`` (native for float32 CPU tensors where the kernel is
            built, else torch), ``"torch"`` or ``"native"`` (see
            :func:`curio.world_models.available_backends`).
        generator: the random source of the initial weights.
        dtype: parameter dtype (float32 by default).
        device: parameter device.

    Inputs of :meth:`forward` are ``batch_first``: ``x`` is ``[B, T, I]`` (or
    ``[M, B, T, I]``; a ``[B, T, I]`` input is shared by all ``M`` models).
    Without peepholes a single model's pass without resets inside the sequence
    runs ``torch.lstm`` on every backend.

    Examples:
        >>> cell = PeepholeLSTM(19, 10, generator=torch.Generator().manual_seed(0))
        >>> out, (h, c) = cell(torch.randn(4, 7, 19))
        >>> out.shape, h.shape
        (torch.Size([4, 7, 10]), torch.Size([4, 10]))
        >>> stack = PeepholeLSTM(19, 10, num_models=3, backend="torch")
        >>> stack(torch.randn(4, 7, 19))[0].shape
        torch.Size([3, 4, 7, 10])
    """

    def __init__(
        self,
        input_size: int,
        hidden_size: int = 10,
        *,
        peephole: bool = True,
        num_models: int | None = None,
        init_range: float | None = 0.1,
        compile: bool = False,
        backend: Backend = "auto",
        generator: torch.Generator | None = None,
        dtype: torch.dtype | None = None,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        for name, value in (("input_size", input_size), ("hidden_size", hidden_size)):
            if not is_int(value) or value < 1:
                raise ValueError(f"PeepholeLSTM: {name} must be a positive int, got {value!r}")
        if num_models is not None and (not is_int(num_models) or num_models < 1):
            raise ValueError(f"PeepholeLSTM: num_models must be None or a positive int, got {num_models!r}")
        if init_range is not None and (
            isinstance(init_range, bool) or not isinstance(init_range, (int, float)) or not (math.isfinite(init_range) and init_range > 0)
        ):
            raise ValueError(f"PeepholeLSTM: init_range must be None or a finite number > 0, got {init_range!r}")
        if not isinstance(peephole, bool):
            raise ValueError(f"PeepholeLSTM: peephole must be a bool, got {peephole!r}")
        self.backend = check_backend(backend, "PeepholeLSTM")
        if dtype is not None and (not isinstance(dtype, torch.dtype) or not dtype.is_floating_point):
            raise ValueError(f"PeepholeLSTM: dtype must be a floating-point torch.dtype, got {dtype!r}")
        self.input_size = input_size
        self.hidden_size = hidden_size
        self.peephole = peephole
        self.num_models = num_models
        self.compile = bool(compile)
        lead = () if num_models is None else (num_models,)
        H = hidden_size
        factory = {"dtype": dtype or torch.get_default_dtype(), "device": device}
        self.weight_ih = nn.Parameter(torch.empty(*lead, 4 * H, input_size, **factory))
        self.weight_hh = nn.Parameter(torch.empty(*lead, 4 * H, H, **factory))
        self.bias = nn.Parameter(torch.empty(*lead, 4 * H, **factory))
        if peephole:
            self.weight_peephole = nn.Parameter(torch.empty(*lead, 3, H, **factory))
        else:
            self.register_parameter("weight_peephole", None)
        self.reset_parameters(init_range, generator=generator)

    @torch.no_grad()
    def reset_parameters(self, init_range: float | None = 0.1, *, generator: torch.Generator | None = None) -> None:
        """Redraws every weight from ``U[-init_range, init_range]`` (``None``: ``1/sqrt(H)``), drawn on the CPU."""
        bound = init_range if init_range is not None else 1.0 / math.sqrt(self.hidden_size)
        for p in self.parameters():
            if p.device.type == "meta":
                continue
            p.copy_((torch.rand(p.shape, generator=generator, dtype=p.dtype) * (2 * bound) - bound).to(p.device))

    def extra_repr(self) -> str:
        return (
            f"{self.input_size}, {self.hidden_size}, peephole={self.peephole}, "
            f"num_models={self.num_models}, backend={self.backend!r}, compile={self.compile}"
        )

    @torch.no_grad()
    def load_lstm_weights(self, lstm: nn.LSTM) -> PeepholeLSTM:
        """Copies a one-layer, unidirectional :class:`nn.LSTM`'s weights in (peepholes set to 0)."""
        if lstm.num_layers != 1 or lstm.bidirectional or lstm.proj_size:
            raise ValueError("load_lstm_weights: lstm must be a one-layer, unidirectional nn.LSTM without projection")
        if (lstm.input_size, lstm.hidden_size) != (self.input_size, self.hidden_size):
            raise ValueError(
                f"load_lstm_weights: lstm has sizes {(lstm.input_size, lstm.hidden_size)}, "
                f"this layer {(self.input_size, self.hidden_size)}"
            )
        b = lstm.bias_ih_l0 + lstm.bias_hh_l0 if lstm.bias else torch.zeros_like(self.bias[..., :])
        self.weight_ih.copy_(lstm.weight_ih_l0.expand_as(self.weight_ih))
        self.weight_hh.copy_(lstm.weight_hh_l0.expand_as(self.weight_hh))
        self.bias.copy_(b.expand_as(self.bias))
        if self.weight_peephole is not None:
            self.weight_peephole.zero_()
        return self

    def stacked_parameters(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """``(weight_ih, weight_hh, bias, weight_peephole)`` with a leading ``[M]`` (``M = 1`` for a single model)."""
        ps = (self.weight_ih, self.weight_hh, self.bias, self.weight_peephole)
        if self.num_models is None:
            return tuple(p.unsqueeze(0) if p is not None else None for p in ps)  # type: ignore[return-value]
        return ps  # type: ignore[return-value]

    def resolve(self, *tensors: torch.Tensor | None) -> str:
        """The backend (``"torch"`` or ``"native"``) a call on ``tensors`` runs on."""
        if self.compile:
            return "torch"
        return resolve_backend(self.backend, [*tensors, *self._parameters.values()], "PeepholeLSTM")

    def _check_input(self, x: torch.Tensor) -> None:
        M = self.num_models
        if not isinstance(x, torch.Tensor):
            raise ValueError(f"PeepholeLSTM: x must be a torch.Tensor, got {type(x).__name__}")
        if x.dim() not in (3, 4) or x.shape[-1] != self.input_size:
            raise ValueError(
                f"PeepholeLSTM: x must be [B, T, {self.input_size}] or [M, B, T, {self.input_size}], got {tuple(x.shape)}"
            )
        if x.dim() == 4 and (M is None or x.shape[0] != M):
            raise ValueError(f"PeepholeLSTM: a 4-D x needs num_models == x.shape[0], got {tuple(x.shape)} with num_models={M}")
        if x.dtype != self.weight_ih.dtype or x.device != self.weight_ih.device:
            raise ValueError(
                f"PeepholeLSTM: x must have the parameters' dtype and device ({self.weight_ih.dtype}, {self.weight_ih.device}), "
                f"got {x.dtype} on {x.device}"
            )

    def forward(
        self,
        x: torch.Tensor,
        state: tuple[torch.Tensor, torch.Tensor] | None = None,
        is_init: torch.Tensor | None = None,
        *,
        return_cells: bool = False,
        readout: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """Runs the layer over sequences.

        Args:
            x: ``[B, T, I]``, or ``[M, B, T, I]`` for a stack of models.
            state: ``(h, c)``, each ``[B, H]`` (``[M, B, H]``); zeros if ``None``.
            is_init: bool ``[B, T]`` (``[M, B, T]``): where True the state is reset
                to zero before that step (a new trajectory starts there).
            return_cells: return the cell state of every step as well:
                ``(outputs, cells, (h, c))``.
            readout: ``(weight [(M,) P, H], bias [(M,) P])`` of a linear map applied
                to every output: the layer then returns ``weight h + bias`` instead
                of ``h`` (fused into the native kernel where it runs).

        Returns:
            ``(outputs [.., B, T, H], (h, c))`` with the state after the last step;
            ``[.., B, T, P]`` outputs with a readout.

        Raises:
            ValueError: a wrongly shaped, typed or placed argument (named in the message).
            RuntimeError: ``backend="native"`` where the kernel is not built.
        """
        self._check_input(x)
        M = self.num_models
        squeeze = M is None
        if x.dim() == 3:
            x = x.unsqueeze(0) if M is None else x.unsqueeze(0).expand(M, *x.shape)
        Mx, B, T, _ = x.shape
        H = self.hidden_size
        if state is None:
            h = x.new_zeros(Mx, B, H)
            c = x.new_zeros(Mx, B, H)
        else:
            if not isinstance(state, (tuple, list)) or len(state) != 2 or not all(isinstance(s, torch.Tensor) for s in state):
                raise ValueError("PeepholeLSTM: state must be a pair of tensors (h, c)")
            h, c = state
            want = (B, H) if squeeze else (Mx, B, H)
            for name, s in (("h", h), ("c", c)):
                if tuple(s.shape) != want:
                    raise ValueError(f"PeepholeLSTM: state {name} must be {list(want)}, got {tuple(s.shape)}")
                if s.dtype != x.dtype or s.device != x.device:
                    raise ValueError(f"PeepholeLSTM: state {name} must have x's dtype and device, got {s.dtype} on {s.device}")
            if squeeze:
                h, c = h.unsqueeze(0), c.unsqueeze(0)
        if readout is not None:
            if return_cells:
                raise ValueError("PeepholeLSTM: return_cells and readout exclude each other")
            w_o, b_o = readout
            lead = () if squeeze else (Mx,)
            if (
                not isinstance(w_o, torch.Tensor) or not isinstance(b_o, torch.Tensor)
                or w_o.dim() != len(lead) + 2 or w_o.shape[:-2] != lead or w_o.shape[-1] != H or b_o.shape != w_o.shape[:-1]
            ):
                raise ValueError(
                    f"PeepholeLSTM: readout must be (weight [(M,) P, {H}], bias [(M,) P]), got "
                    f"{_shape_of(readout[0])} and {_shape_of(readout[1])}"
                )
            if w_o.dtype != x.dtype or b_o.dtype != x.dtype or w_o.device != x.device or b_o.device != x.device:
                raise ValueError("PeepholeLSTM: readout weight and bias must have x's dtype and device")
        backend = self.resolve(x, h, c, *(readout or ()))
        keep = None
        if is_init is not None:
            if not isinstance(is_init, torch.Tensor):
                raise ValueError(f"PeepholeLSTM: is_init must be a bool tensor, got {type(is_init).__name__}")
            if squeeze:
                is_init = is_init.unsqueeze(0)
            if is_init.dim() == 2:
                is_init = is_init.unsqueeze(0)
            if is_init.dim() != 3 or is_init.shape[1:] != (B, T) or is_init.shape[0] not in (1, Mx):
                raise ValueError(f"PeepholeLSTM: is_init must be [B, T] = {[B, T]} (or [M, B, T]), got {tuple(is_init.shape)}")
            is_init = is_init.to(x.device).expand(Mx, B, T).bool()
            if not _inspectable(is_init) or bool(is_init[..., 1:].any()):
                keep = (~is_init).unsqueeze(-1).to(x.dtype)
            else:
                k0 = (~is_init[..., 0]).unsqueeze(-1).to(x.dtype)
                h, c = h * k0, c * k0
        if backend == "native" and readout is not None and not _lanes(x) and not (squeeze and self.weight_peephole is None and keep is None):
            # lstm_layer's per-sequence path with its readout in one graph node and one C call each
            # way, on the parameters as they are: a single model's outputs come without the [M]
            p = (self.weight_ih, self.weight_hh, self.bias, self.weight_peephole)
            y, hn, cn = seq_readout(x, *p, h.contiguous(), c.contiguous(), _c(keep), *readout)[:3]  # type: ignore[misc]
            return y, (hn, cn)
        if readout is not None and squeeze:
            readout = (readout[0].unsqueeze(0), readout[1].unsqueeze(0))
        w_ih, w_hh, b, w_p = self.stacked_parameters()
        if squeeze and w_p is None and keep is None and not return_cells:
            out, hn, cn = torch_lstm(x[0], w_ih[0], w_hh[0], b[0], h[0], c[0], self.training)
            if readout is not None:
                out = torch.nn.functional.linear(out, readout[0][0], readout[1][0])
            return out, (hn, cn)
        if backend == "torch" and self.compile:
            out, cells, hn, cn = _compiled_scan()(x, w_ih, w_hh, b, w_p, h, c, keep)
            res: tuple = (_apply_readout(out, readout), hn, cn) if readout is not None else (out, cells, hn, cn)
        else:
            res = lstm_layer(x, w_ih, w_hh, b, w_p, h, c, keep, readout, backend=backend)
        if readout is not None:
            y, hn, cn = res
            return (y[0], (hn[0], cn[0])) if squeeze else (y, (hn, cn))
        out, cells, hn, cn = res
        if squeeze:
            out, cells, hn, cn = out[0], cells[0], hn[0], cn[0]
        if return_cells:
            return out, cells, (hn, cn)  # type: ignore[return-value]
        return out, (hn, cn)
