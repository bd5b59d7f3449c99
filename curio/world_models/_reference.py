"""The "torch" backend: the peephole LSTM in plain PyTorch operations, differentiated by autograd.

Runs on every device and dtype, and under ``torch.func`` (``vmap``, ``grad``,
``functional_call``) and ``torch.compile``, with no data-dependent Python
branch. :func:`lstm_scan` is autograd's loop; :func:`lstm_scan_bptt` (what
the torch backend runs) gives the same numbers with a hand-written backward
through time. Parameters of a stack of ``M`` models carry a
leading ``[M]`` and every step is one batched matmul over the stack (the same
numbers as ``torch.vmap`` of the single-model computation).
"""

from __future__ import annotations

import torch

__all__ = ["lstm_rollout_reference", "lstm_scan", "lstm_scan_bptt", "torch_lstm"]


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


class _ScanBPTT(torch.autograd.Function):
    """:func:`lstm_scan` with a hand-written backward through time: a few tensor ops per step each way.

    The forward loop runs without autograd's bookkeeping, the input and forget
    gates' peepholes folded into the recurrent matmul (``[h, c] @ [W_hh,
    diag(p)]^T``), and returns, besides ``hs`` and ``cs``, what the backward
    needs (the gates after their nonlinearity, the states each step starts
    from). The backward turns them into per-step factors in a few
    whole-sequence ops, runs the recurrence back in time (six ops a step) and
    gets every weight's gradient from one matmul over all steps. Its
    backward is not itself differentiable; :func:`lstm_scan_bptt` runs
    :func:`lstm_scan` instead under ``torch.func`` transforms.
    """

    @staticmethod
    def forward(x, weight_ih, weight_hh, bias, weight_peephole, h, c, keep):
        M, B, T, _ = x.shape
        H = weight_hh.shape[-1]
        xp = torch.baddbmm(bias.unsqueeze(1), x.reshape(M, B * T, -1), weight_ih.transpose(1, 2))
        xs = xp.view(M, B, T, 4 * H).unbind(2)
        ks = keep.unbind(2) if keep is not None else None
        peep = weight_peephole is not None
        if peep:
            # [W_hh | D] with D = [diag(p_i); diag(p_f); 0; 0]: one matmul adds p_i c and p_f c
            d = torch.cat([torch.diag_embed(weight_peephole[:, :2]).reshape(M, 2 * H, H), weight_hh.new_zeros(M, 2 * H, H)], 1)
            w_rec = torch.cat([weight_hh, d], 2).transpose(1, 2)  # [M, 2H, 4H]
            p_o = weight_peephole[:, 2].unsqueeze(1)
        else:
            w_rec = weight_hh.transpose(1, 2)
        hs, cs, s_in, i_s, f_s, g_s, o_s = [], [], [], [], [], [], []
        for t in range(T):
            s = torch.cat([h, c], -1) if peep else h
            if ks is not None:
                s = s * ks[t]
                c = s[..., H:] if peep else c * ks[t]
            s_in.append(s)
            # (unsafe_chunk: views without autograd's view tracking, which this no-grad loop does not need)
            a_i, a_f, a_g, a_o = torch.baddbmm(xs[t], s, w_rec).unsafe_chunk(4, -1)
            i = torch.sigmoid(a_i)
            f = torch.sigmoid(a_f)
            g = torch.tanh(a_g)
            c = torch.addcmul(f * c, i, g)
            o = torch.sigmoid(torch.addcmul(a_o, p_o, c) if peep else a_o)
            h = o * torch.tanh(c)
            i_s.append(i)
            f_s.append(f)
            g_s.append(g)
            o_s.append(o)
            hs.append(h)
            cs.append(c)
        hs, cs, s_in = torch.stack(hs, 2), torch.stack(cs, 2), torch.stack(s_in, 2)
        gates = torch.cat([torch.stack(i_s, 2), torch.stack(f_s, 2), torch.stack(g_s, 2), torch.stack(o_s, 2)], -1)
        return hs, cs, gates, s_in

    @staticmethod
    def setup_context(ctx, inputs, output):
        x, weight_ih, weight_hh, bias, weight_peephole, h, c, keep = inputs
        hs, cs, gates, s_in = output
        ctx.save_for_backward(x, weight_ih, weight_hh, weight_peephole, c, keep, cs, gates, s_in)
        ctx.mark_non_differentiable(gates, s_in)
        ctx.set_materialize_grads(False)

    @staticmethod
    def backward(ctx, d_hs, d_cs, _gates, _s_in):
        if torch.is_grad_enabled():
            raise RuntimeError(
                "lstm_scan_bptt: the torch backend's backward is not itself differentiable (create_graph=True); "
                "for gradients of gradients use torch.func (e.g. torch.func.jacrev of torch.func.grad), "
                "under which it runs autograd's loop"
            )
        x, weight_ih, weight_hh, weight_peephole, c0, keep, cs, gates, s_in = ctx.saved_tensors
        M, B, T, I = x.shape
        H = weight_hh.shape[-1]
        i, f, g, o = gates.split(H, -1)
        h_in = s_in[..., :H]
        if weight_peephole is not None:
            c_in = s_in[..., H:]
        else:
            c_in = torch.cat([c0.unsqueeze(2), cs[:, :, :-1]], 2)
            if keep is not None:
                c_in = c_in * keep
        tc = torch.tanh(cs)
        # per-step factors for all steps at once: dc = dc_in + dh k_c,
        # da = [dc, dc, dc, dh] k4, the gradient of the cell state step t started from = dc k_prev
        k_o = tc * o * (1 - o)
        k_c = o * (1 - tc * tc)
        k_i, k_f = g * i * (1 - i), c_in * f * (1 - f)
        k4 = torch.cat([k_i, k_f, i * (1 - g * g), k_o], -1)
        k_prev = f
        if weight_peephole is not None:
            p_i, p_f, p_o = weight_peephole[:, None, None].unbind(3)  # [M, 1, 1, H] each
            k_c = torch.addcmul(k_c, k_o, p_o)
            k_prev = k_prev + k_i * p_i + k_f * p_f
        if keep is not None:
            k_prev = k_prev * keep  # the state step t starts from is the last one times keep[t]
        k_c, k4, k_prev = k_c.unbind(2), k4.unbind(2), k_prev.unbind(2)
        zero = cs.new_zeros(M, B, H)
        d_hs = d_hs.unbind(2) if d_hs is not None else [zero] * T
        d_cs = d_cs.unbind(2) if d_cs is not None else None
        ks = keep.unbind(2) if keep is not None else None
        dh, dc = d_hs[T - 1], d_cs[T - 1] if d_cs is not None else zero
        das = []
        for t in range(T - 1, -1, -1):
            # dh, dc: the gradients of h_t and c_t (from the outputs and from step t + 1)
            dc = torch.addcmul(dc, dh, k_c[t])
            da = torch.cat([dc, dc, dc, dh], -1) * k4[t]
            das.append(da)
            last = t == 0
            if ks is None:
                dh = torch.bmm(da, weight_hh) if last else torch.baddbmm(d_hs[t - 1], da, weight_hh)
            else:
                dh = torch.bmm(da, weight_hh) * ks[t] if last else torch.addcmul(d_hs[t - 1], torch.bmm(da, weight_hh), ks[t])
            dc = dc * k_prev[t] if last or d_cs is None else torch.addcmul(d_cs[t - 1], dc, k_prev[t])
        da = torch.stack(das[::-1], 2)  # [M, B, T, 4H]
        da_t = da.reshape(M, B * T, 4 * H).transpose(1, 2)
        d_x = torch.bmm(da.reshape(M, B * T, 4 * H), weight_ih).view(M, B, T, I)
        d_w_ih = torch.bmm(da_t, x.reshape(M, B * T, I))
        d_w_hh = torch.bmm(da_t, h_in.reshape(M, B * T, H))
        d_b = da_t.sum(2)
        d_p = None
        if weight_peephole is not None:
            d_p = torch.stack([(da[..., :H] * c_in).sum((1, 2)), (da[..., H : 2 * H] * c_in).sum((1, 2)),
                               (da[..., 3 * H :] * cs).sum((1, 2))], 1)
        return d_x, d_w_ih, d_w_hh, d_b, d_p, dh, dc, None


def lstm_scan_bptt(
    x: torch.Tensor,
    weight_ih: torch.Tensor,
    weight_hh: torch.Tensor,
    bias: torch.Tensor,
    weight_peephole: torch.Tensor | None,
    h: torch.Tensor,
    c: torch.Tensor,
    keep: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`lstm_scan` (same arguments, results and gradients) with a hand-written backward through time.

    What the torch backend runs: several times fewer tensor ops per step than
    autograd's loop. Under ``torch.func`` transforms (``vmap``, ``grad``,
    ``jacrev``, ``jvp``, ...) it runs :func:`lstm_scan`, so that every
    composition of them holds; outside them its backward is not itself
    differentiable (``create_graph=True`` raises a ``RuntimeError``).

    Examples:
        >>> M, B, T, I, H = 1, 2, 3, 4, 5
        >>> args = (torch.randn(M, B, T, I), torch.randn(M, 4 * H, I), torch.randn(M, 4 * H, H),
        ...     torch.randn(M, 4 * H), torch.randn(M, 3, H), torch.zeros(M, B, H), torch.zeros(M, B, H))
        >>> torch.allclose(lstm_scan_bptt(*args)[0], lstm_scan(*args)[0], atol=1e-6)
        True
    """
    if torch._C._are_functorch_transforms_active():
        return lstm_scan(x, weight_ih, weight_hh, bias, weight_peephole, h, c, keep)
    hs, cs = _ScanBPTT.apply(x, weight_ih, weight_hh, bias, weight_peephole, h, c, keep)[:2]
    return hs, cs, hs[:, :, -1], cs[:, :, -1]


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
