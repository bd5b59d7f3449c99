"""The "torch" backend: the peephole LSTM in plain PyTorch operations, differentiated by autograd.

Runs on every device and dtype, and under ``torch.func`` (``vmap``, ``grad``,
``functional_call``) and ``torch.compile``: no custom autograd function, no
data-dependent Python branch. Parameters of a stack of ``M`` models carry a
leading ``[M]`` and every step is one batched matmul over the stack (the same
numbers as ``torch.vmap`` of the single-model computation).
"""

from __future__ import annotations

import torch

__all__ = ["lstm_rollout_reference", "lstm_scan", "torch_lstm"]


def _peep(weight_peephole: torch.Tensor | None):
    if weight_peephole is None:
        return None, None, None
    return weight_peephole[:, 0].unsqueeze(1), weight_peephole[:, 1].unsqueeze(1), weight_peephole[:, 2].unsqueeze(1)


def _cell(gates: torch.Tensor, c: torch.Tensor, p_i, p_f, p_o) -> tuple[torch.Tensor, torch.Tensor]:
    a_i, a_f, a_g, a_o = gates.chunk(4, dim=-1)
    if p_i is not None:
        a_i = torch.addcmul(a_i, p_i, c)
        a_f = torch.addcmul(a_f, p_f, c)
    c = torch.addcmul(torch.sigmoid(a_f) * c, torch.sigmoid(a_i), torch.tanh(a_g))
    if p_o is not None:
        a_o = torch.addcmul(a_o, p_o, c)
    return torch.sigmoid(a_o) * torch.tanh(c), c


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
    """Runs a stack of ``M`` peephole LSTMs over whole sequences (a loop over time, autograd's backward).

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
    p_i, p_f, p_o = _peep(weight_peephole)
    outputs, cells = [], []
    for t in range(T):
        if ks is not None:
            h = h * ks[t]
            c = c * ks[t]
        h, c = _cell(torch.baddbmm(xs[t], h, w_hh_t), c, p_i, p_f, p_o)
        outputs.append(h)
        cells.append(c)
    return torch.stack(outputs, dim=2), torch.stack(cells, dim=2), h, c


def torch_lstm(
    x: torch.Tensor, weight_ih: torch.Tensor, weight_hh: torch.Tensor, bias: torch.Tensor, h: torch.Tensor, c: torch.Tensor,
    train: bool = False,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One model without peepholes over ``x [B, T, I]`` by ``torch.lstm`` (cuDNN / MKL-DNN): ``(out, hN, cN)``."""
    params = [weight_ih, weight_hh, bias, torch.zeros_like(bias)]
    out, hn, cn = torch.lstm(x, (h.unsqueeze(0), c.unsqueeze(0)), params, True, 1, 0.0, train, False, True)
    return out, hn[0], cn[0]


def lstm_rollout_reference(
    x_ctrl: torch.Tensor,
    p0: torch.Tensor,
    weight_ih: torch.Tensor,
    weight_hh: torch.Tensor,
    bias: torch.Tensor,
    weight_peephole: torch.Tensor | None,
    head_weight: torch.Tensor,
    head_bias: torch.Tensor,
    residual: bool,
) -> torch.Tensor:
    """The free-running rollout of :func:`curio.world_models.lstm_rollout` in PyTorch (same arguments and result).

    Without peepholes and for one model (``M = 1``) each step is ``torch.lstm_cell``.

    Examples:
        >>> M, B, L, H = 1, 2, 3, 5
        >>> lstm_rollout_reference(torch.zeros(M, B, L, 13), torch.zeros(M, B, 6), torch.zeros(M, 4 * H, 19),
        ...     torch.zeros(M, 4 * H, H), torch.zeros(M, 4 * H), None, torch.zeros(M, 6, H),
        ...     torch.zeros(M, 6), True).shape
        torch.Size([1, 2, 3, 6])
    """
    M, B, L, Ic = x_ctrl.shape
    H = weight_hh.shape[-1]
    h = x_ctrl.new_zeros(M, B, H)
    c = x_ctrl.new_zeros(M, B, H)
    p = p0
    outputs = []
    if weight_peephole is None and M == 1:
        w_ih, w_hh, b, w_o, b_o = weight_ih[0], weight_hh[0], bias[0], head_weight[0], head_bias[0]
        zero_b = torch.zeros_like(b)
        h, c, p = h[0], c[0], p[0]
        xs = x_ctrl[0].unbind(1)
        for t in range(L):
            h, c = torch.lstm_cell(torch.cat([xs[t], p], -1), (h, c), w_ih, w_hh, b, zero_b)
            y = torch.nn.functional.linear(h, w_o, b_o)
            p = p + y if residual else y
            outputs.append(p)
        return torch.stack(outputs, dim=1).unsqueeze(0)
    xp = torch.baddbmm(bias.unsqueeze(1), x_ctrl.reshape(M, B * L, Ic), weight_ih[..., :Ic].transpose(1, 2))
    xs = xp.view(M, B, L, 4 * H).unbind(2)
    # one matmul per step for the recurrent and the pose input: [h, p] @ [W_hh, W_ip]^T
    w_rec = torch.cat([weight_hh, weight_ih[..., Ic:]], -1).transpose(1, 2)  # [M, H + P, 4H]
    w_out = head_weight.transpose(1, 2)
    b_out = head_bias.unsqueeze(1)
    p_i, p_f, p_o = _peep(weight_peephole)
    for t in range(L):
        h, c = _cell(torch.baddbmm(xs[t], torch.cat([h, p], -1), w_rec), c, p_i, p_f, p_o)
        y = torch.baddbmm(b_out, h, w_out)
        p = p + y if residual else y
        outputs.append(p)
    return torch.stack(outputs, dim=2)
