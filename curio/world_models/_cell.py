"""The LSTM layer of the world model: forget gates and peephole connections.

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
layer, ``batch_first``; its two biases summed into one), and the layer then
runs on ``torch.lstm`` as its fast path.

The layer optionally holds a stack of ``num_models`` independent networks
(every parameter gets a leading dimension ``[M]``): the models then run as one
batched computation, used to train the folds of a cross-validation together.
"""

from __future__ import annotations

import math
from typing import Callable

import torch
from torch import nn

__all__ = ["PeepholeLSTM", "lstm_scan"]


def lstm_scan(
    x: torch.Tensor,
    weight_ih: torch.Tensor,
    weight_hh: torch.Tensor,
    bias: torch.Tensor,
    weight_peephole: torch.Tensor | None,
    h: torch.Tensor,
    c: torch.Tensor,
    keep: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Runs a stack of ``M`` peephole LSTMs over whole sequences (a Python loop over time).

    Args:
        x: inputs ``[M, B, T, I]``.
        weight_ih: ``[M, 4H, I]``.
        weight_hh: ``[M, 4H, H]``.
        bias: ``[M, 4H]``.
        weight_peephole: ``[M, 3, H]`` (input, forget, output gate) or ``None`` for none.
        h: initial hidden state ``[M, B, H]``.
        c: initial cell state ``[M, B, H]``.
        keep: ``[M, B, T, 1]`` with 0 where the state is reset before step t, else 1; or ``None``.

    Returns:
        hidden outputs ``[M, B, T, H]``, cell states ``[M, B, T, H]``, last ``h`` and
        last ``c`` (``[M, B, H]`` each).

    Examples:
        >>> M, B, T, I, H = 1, 2, 3, 4, 5
        >>> out, cs, h, c = lstm_scan(torch.zeros(M, B, T, I), torch.zeros(M, 4 * H, I),
        ...     torch.zeros(M, 4 * H, H), torch.zeros(M, 4 * H), None,
        ...     torch.zeros(M, B, H), torch.zeros(M, B, H))
        >>> out.shape, h.shape
        (torch.Size([1, 2, 3, 5]), torch.Size([1, 2, 5]))
    """
    M, B, T, _ = x.shape
    H = weight_hh.shape[-1]
    xp = torch.baddbmm(bias.unsqueeze(1), x.reshape(M, B * T, -1), weight_ih.transpose(1, 2))
    # unbind once: indexing xp[:, :, t] per step would make backward O(T^2)
    xs = xp.view(M, B, T, 4 * H).unbind(2)
    ks = keep.unbind(2) if keep is not None else None
    w_hh_t = weight_hh.transpose(1, 2)
    if weight_peephole is not None:
        p_i = weight_peephole[:, 0].unsqueeze(1)
        p_f = weight_peephole[:, 1].unsqueeze(1)
        p_o = weight_peephole[:, 2].unsqueeze(1)
    outputs = []
    cells = []
    for t in range(T):
        if ks is not None:
            k = ks[t]
            h = h * k
            c = c * k
        gates = torch.baddbmm(xs[t], h, w_hh_t)
        a_i, a_f, a_g, a_o = gates.chunk(4, dim=-1)
        if weight_peephole is not None:
            a_i = torch.addcmul(a_i, p_i, c)
            a_f = torch.addcmul(a_f, p_f, c)
        c = torch.addcmul(torch.sigmoid(a_f) * c, torch.sigmoid(a_i), torch.tanh(a_g))
        if weight_peephole is not None:
            a_o = torch.addcmul(a_o, p_o, c)
        h = torch.sigmoid(a_o) * torch.tanh(c)
        outputs.append(h)
        cells.append(c)
    return torch.stack(outputs, dim=2), torch.stack(cells, dim=2), h, c


_COMPILED: dict[str, Callable] = {}


def _compiled_scan() -> Callable:
    fn = _COMPILED.get("scan")
    if fn is None:
        fn = torch.compile(lstm_scan, dynamic=False)
        _COMPILED["scan"] = fn
    return fn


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
        compile: run the whole-sequence loop through ``torch.compile`` (a cold
            compile per input shape takes tens of seconds).
        generator: the random source of the initial weights.
        dtype: parameter dtype (float32 by default).

    Inputs of :meth:`forward` are ``batch_first``: ``x`` is ``[B, T, I]`` (or
    ``[M, B, T, I]``; a ``[B, T, I]`` input is shared by all ``M`` models).

    Examples:
        >>> cell = PeepholeLSTM(19, 10, generator=torch.Generator().manual_seed(0))
        >>> out, (h, c) = cell(torch.randn(4, 7, 19))
        >>> out.shape, h.shape
        (torch.Size([4, 7, 10]), torch.Size([4, 10]))
        >>> stack = PeepholeLSTM(19, 10, num_models=3)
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
        generator: torch.Generator | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__()
        for name, value in (("input_size", input_size), ("hidden_size", hidden_size)):
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"PeepholeLSTM: {name} must be a positive int, got {value!r}")
        if num_models is not None and (not isinstance(num_models, int) or num_models < 1):
            raise ValueError(f"PeepholeLSTM: num_models must be None or a positive int, got {num_models!r}")
        if init_range is not None and not (math.isfinite(init_range) and init_range > 0):
            raise ValueError(f"PeepholeLSTM: init_range must be None or a finite number > 0, got {init_range!r}")
        self.input_size = input_size
        self.hidden_size = hidden_size
        self.peephole = peephole
        self.num_models = num_models
        self.compile = compile
        lead = () if num_models is None else (num_models,)
        H = hidden_size
        factory = {"dtype": dtype or torch.get_default_dtype()}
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
        """Redraws every weight from ``U[-init_range, init_range]`` (``None``: ``1/sqrt(H)``)."""
        bound = init_range if init_range is not None else 1.0 / math.sqrt(self.hidden_size)
        for p in self.parameters():
            p.copy_(torch.rand(p.shape, generator=generator, dtype=p.dtype) * (2 * bound) - bound)

    def extra_repr(self) -> str:
        return (
            f"{self.input_size}, {self.hidden_size}, peephole={self.peephole}, "
            f"num_models={self.num_models}, compile={self.compile}"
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

    def _stacked(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        ps = (self.weight_ih, self.weight_hh, self.bias, self.weight_peephole)
        if self.num_models is None:
            return tuple(p.unsqueeze(0) if p is not None else None for p in ps)  # type: ignore[return-value]
        return ps  # type: ignore[return-value]

    def forward(
        self,
        x: torch.Tensor,
        state: tuple[torch.Tensor, torch.Tensor] | None = None,
        is_init: torch.Tensor | None = None,
        *,
        return_cells: bool = False,
    ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """Runs the layer over sequences.

        Args:
            x: ``[B, T, I]``, or ``[M, B, T, I]`` for a stack of models.
            state: ``(h, c)``, each ``[B, H]`` (``[M, B, H]``); zeros if ``None``.
            is_init: bool ``[B, T]`` (``[M, B, T]``): where True the state is reset
                to zero before that step (a new trajectory starts there).
            return_cells: return the cell state of every step as well:
                ``(outputs, cells, (h, c))``.

        Returns:
            ``(outputs [.., B, T, H], (h, c))`` with the state after the last step.
        """
        M = self.num_models
        if x.dim() not in (3, 4) or x.shape[-1] != self.input_size:
            raise ValueError(
                f"PeepholeLSTM: x must be [B, T, {self.input_size}] or [M, B, T, {self.input_size}], "
                f"got {tuple(x.shape)}"
            )
        if x.dim() == 4 and (M is None or x.shape[0] != M):
            raise ValueError(f"PeepholeLSTM: a 4-D x needs num_models == x.shape[0], got {tuple(x.shape)} with num_models={M}")
        squeeze = M is None
        if x.dim() == 3:
            x = x.unsqueeze(0).expand(M or 1, *x.shape)
        Mx, B, T, _ = x.shape
        H = self.hidden_size
        if state is None:
            h = x.new_zeros(Mx, B, H)
            c = x.new_zeros(Mx, B, H)
        else:
            h, c = state
            if squeeze:
                h, c = h.unsqueeze(0), c.unsqueeze(0)
            if h.shape != (Mx, B, H) or c.shape != (Mx, B, H):
                raise ValueError(f"PeepholeLSTM: state tensors must be {'' if squeeze else '[M, '}[B, H] = {(B, H)}, got {tuple(h.shape)}")
        keep = None
        if is_init is not None:
            if squeeze:
                is_init = is_init.unsqueeze(0)
            if is_init.dim() == 2:
                is_init = is_init.unsqueeze(0)
            is_init = is_init.expand(Mx, B, T).bool()
            if bool(is_init[..., 1:].any()):
                keep = (~is_init).unsqueeze(-1).to(x.dtype)
            else:
                k0 = (~is_init[..., 0]).unsqueeze(-1).to(x.dtype)
                h, c = h * k0, c * k0
        w_ih, w_hh, b, w_p = self._stacked()
        if squeeze and w_p is None and keep is None and not return_cells:
            out, (hn, cn) = self._torch_lstm(x[0], h[0], c[0])
            return out, (hn, cn)
        fn = _compiled_scan() if self.compile else lstm_scan
        out, cells, hn, cn = fn(x, w_ih, w_hh, b, w_p, h, c, keep)
        if squeeze:
            out, cells, hn, cn = out[0], cells[0], hn[0], cn[0]
        if return_cells:
            return out, cells, (hn, cn)  # type: ignore[return-value]
        return out, (hn, cn)

    def _torch_lstm(self, x: torch.Tensor, h: torch.Tensor, c: torch.Tensor):
        params = [self.weight_ih, self.weight_hh, self.bias, torch.zeros_like(self.bias)]
        out, hn, cn = torch.lstm(x, (h.unsqueeze(0), c.unsqueeze(0)), params, True, 1, 0.0, self.training, False, True)
        return out, (hn[0], cn[0])
