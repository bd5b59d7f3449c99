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

With peepholes (or resets, or a stack) the layer runs :func:`fused_lstm_scan`
with a hand-written backward: in float32 the whole layer (input projection,
recurrence, all gradients) is one call of a small compiled C kernel
(:mod:`curio.world_models._kernel`) that runs the sequences of a model in SIMD
lanes (the models of a stack on :func:`set_kernel_threads` threads); in
float64 the input projection is one matmul and the loop over time is in C;
where no kernel can be built, everything runs in PyTorch.
:func:`lstm_scan` is the plain autograd reference (and what ``compile=True``
hands to ``torch.compile``); :func:`lstm_rollout` runs the model on its own
predictions (open loop) for the free-running training loss.

The layer optionally holds a stack of ``num_models`` independent networks
(every parameter gets a leading dimension ``[M]``): the models then run as one
batched computation, used to train the folds of a cross-validation together.
"""

from __future__ import annotations

import math
import os
import threading
from collections.abc import Callable

import torch
from torch import nn

from ._kernel import kernel, lane_count, ptr

__all__ = ["PeepholeLSTM", "fused_lstm_scan", "kernel_threads", "lstm_rollout", "lstm_scan", "set_kernel_threads"]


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


class _FusedScan(torch.autograd.Function):
    """The recurrence of :func:`lstm_scan` with a hand-written backward through time.

    Inputs are time-major: ``xp [T, M, B, 4H]`` (the input projection plus bias,
    computed outside for all steps in one matmul), ``keep [T, M, B, 1]`` or
    ``None``. The forward loop does one small matmul (``h W_hh^T``) and a few
    in-place element-wise ops per step into preallocated buffers; the backward
    loop one matmul (``da W_hh``) and four element-wise ops per step, with every
    term that does not depend on the recurrence computed for all steps at once.
    """

    @staticmethod
    def forward(ctx, xp, weight_hh, weight_peephole, h0, c0, keep, batch_major=False):  # type: ignore[override]
        # time-major [T, M, B, .] buffers; batch-major [M, B, T, .] (kernel only) spares the
        # caller the permutes (and copies) of the inputs and outputs
        if batch_major:
            M, B, T, G4 = xp.shape
            ctx.strides = (1, T)
        else:
            T, M, B, G4 = xp.shape
            ctx.strides = (M * B, 1)
        H = G4 // 4
        hs = xp.new_empty(*xp.shape[:-1], H)
        cs = xp.new_empty(*xp.shape[:-1], H)
        h0, c0 = h0.contiguous(), c0.contiguous()
        lib = _kernel_for(xp)
        ctx.use_kernel = lib is not None
        ctx.dims = (T, M, B, H)
        if lib is not None:
            weight_hh = weight_hh.contiguous()
            wp = weight_peephole.contiguous() if weight_peephole is not None else None
            gates = torch.empty_like(xp)
            tcs = xp.new_empty(*xp.shape[:-1], H)
            fn = lib.lstm_fwd_f32 if xp.dtype == torch.float32 else lib.lstm_fwd_f64
            fn(T, M, B, H, *ctx.strides, *map(ptr, (xp, weight_hh, wp, h0, c0, keep, gates, hs, cs, tcs)))
            ctx.save_for_backward(gates, hs, cs, tcs, weight_hh, wp, h0, c0, keep)
            ctx.set_materialize_grads(False)
            return hs, cs
        gates = torch.empty_like(xp)
        tcs = xp.new_empty(*xp.shape[:-1], H)
        w_hh_t = weight_hh.transpose(1, 2)
        peep = weight_peephole is not None
        if peep:
            p_i = weight_peephole[:, 0].unsqueeze(1)
            p_f = weight_peephole[:, 1].unsqueeze(1)
            p_o = weight_peephole[:, 2].unsqueeze(1)
        g_all = gates.unbind(0)
        g_i = gates[..., :H].unbind(0)
        g_f = gates[..., H : 2 * H].unbind(0)
        g_if = gates[..., : 2 * H].unbind(0)
        g_g = gates[..., 2 * H : 3 * H].unbind(0)
        g_o = gates[..., 3 * H :].unbind(0)
        xs, hl, cl, tl = xp.unbind(0), hs.unbind(0), cs.unbind(0), tcs.unbind(0)
        ks = keep.unbind(0) if keep is not None else None
        h, c = h0, c0
        for t in range(T):
            if ks is not None:
                h = h * ks[t]
                c = c * ks[t]
            torch.baddbmm(xs[t], h, w_hh_t, out=g_all[t])
            if peep:
                torch.addcmul(g_i[t], p_i, c, out=g_i[t])
                torch.addcmul(g_f[t], p_f, c, out=g_f[t])
            torch.sigmoid(g_if[t], out=g_if[t])
            torch.tanh(g_g[t], out=g_g[t])
            c_new = torch.mul(g_f[t], c, out=cl[t])
            c_new.addcmul_(g_i[t], g_g[t])
            if peep:
                torch.addcmul(g_o[t], p_o, c_new, out=g_o[t])
            torch.sigmoid(g_o[t], out=g_o[t])
            tc = torch.tanh(c_new, out=tl[t])
            h = torch.mul(g_o[t], tc, out=hl[t])
            c = c_new
        ctx.save_for_backward(gates, hs, cs, tcs, weight_hh, weight_peephole, h0, c0, keep)
        ctx.set_materialize_grads(False)
        return hs, cs

    @staticmethod
    def backward(ctx, d_hs, d_cs):  # type: ignore[override]
        T, M, B, H = ctx.dims
        d_hs = d_hs.contiguous() if d_hs is not None else None
        d_cs = d_cs.contiguous() if d_cs is not None else None
        gates, hs, cs, tcs, weight_hh, weight_peephole, h0, c0, keep = ctx.saved_tensors
        peep = weight_peephole is not None
        if ctx.use_kernel:
            lib = kernel()
            da = torch.empty_like(gates)
            dh_rec = gates.new_zeros(M, B, H)
            dc_next = gates.new_zeros(M, B, H)
            d_w_hh = torch.zeros_like(weight_hh)
            d_peep = torch.zeros_like(weight_peephole) if peep else None
            fn = lib.lstm_bwd_f32 if gates.dtype == torch.float32 else lib.lstm_bwd_f64
            fn(T, M, B, H, *ctx.strides, *map(ptr, (gates, cs, tcs, weight_hh, weight_peephole, c0, keep, d_hs, d_cs, hs, h0, da, dh_rec, dc_next, d_w_hh, d_peep)))
            return da, d_w_hh, d_peep, dh_rec, dc_next, None, None
        # the states each step read (after the resets)
        h_prev = torch.cat([h0.unsqueeze(0), hs[:-1]], 0)
        c_prev = torch.cat([c0.unsqueeze(0), cs[:-1]], 0)
        if keep is not None:
            h_prev = h_prev * keep
            c_prev = c_prev * keep
        i, f, g, o = gates[..., :H], gates[..., H : 2 * H], gates[..., 2 * H : 3 * H], gates[..., 3 * H :]
        # da_o = dh * A ; dc = dc_next + d_cs + dh * Bc ; da_{i,f,g} = dc * C ; dc_prev = dc * D
        A = tcs * o * (1 - o)
        Bc = o * (1 - tcs * tcs)
        C = torch.stack([g * i * (1 - i), c_prev * f * (1 - f), i * (1 - g * g)], -2)  # [T, M, B, 3, H]
        D = f.clone()
        if peep:
            p_i = weight_peephole[:, 0].view(1, M, 1, H)
            p_f = weight_peephole[:, 1].view(1, M, 1, H)
            p_o = weight_peephole[:, 2].view(1, M, 1, H)
            Bc = Bc + A * p_o
            D = D + C[..., 0, :] * p_i + C[..., 1, :] * p_f
        if keep is not None:
            D = D * keep
        da = gates.new_empty(T, M, B, 4 * H)
        da_ifg = da[..., : 3 * H].view(T, M, B, 3, H).unbind(0)
        da_o = da[..., 3 * H :].unbind(0)
        das = da.unbind(0)
        Cs, As, Bs, Ds = C.unbind(0), A.unbind(0), Bc.unbind(0), D.unbind(0)
        ks = keep.unbind(0) if keep is not None else None
        dhs = d_hs.unbind(0) if d_hs is not None else None
        dcs = d_cs.unbind(0) if d_cs is not None else None
        dh_rec = gates.new_zeros(M, B, H)
        dc_next = gates.new_zeros(M, B, H)
        for t in range(T - 1, -1, -1):
            dh = dh_rec + dhs[t] if dhs is not None else dh_rec
            dc = torch.addcmul(dc_next, dh, Bs[t])
            if dcs is not None:
                dc = dc + dcs[t]
            torch.mul(Cs[t], dc.unsqueeze(-2), out=da_ifg[t])
            torch.mul(dh, As[t], out=da_o[t])
            dc_next = dc * Ds[t]
            dh_rec = torch.bmm(das[t], weight_hh)
            if ks is not None:
                dh_rec = dh_rec * ks[t]
        return (*_FusedScan._weight_grads(ctx, da, h_prev, c_prev, cs, dh_rec, dc_next, weight_peephole), None)

    @staticmethod
    def _weight_grads(ctx, da, h_prev, c_prev, cs, dh0, dc0, weight_peephole):
        T, M, B, G4 = da.shape
        H = G4 // 4
        d_w_hh = None
        if ctx.needs_input_grad[1]:
            d_w_hh = torch.bmm(da.permute(1, 3, 0, 2).reshape(M, 4 * H, T * B), h_prev.permute(1, 0, 2, 3).reshape(M, T * B, H))
        d_peep = None
        if weight_peephole is not None and ctx.needs_input_grad[2]:
            d_peep = torch.stack(
                [(da[..., :H] * c_prev).sum((0, 2)), (da[..., H : 2 * H] * c_prev).sum((0, 2)), (da[..., 3 * H :] * cs).sum((0, 2))], 1
            )
        return da, d_w_hh, d_peep, dh0, dc0, None


class _LaneLayer(torch.autograd.Function):
    """The whole float32 layer (input projection, recurrence, their gradients) in the lane kernel.

    ``x [M, B, T, I]`` with contiguous features (other strides free, so a batch
    expanded over the models is not copied); ``keep [M, B, T, 1]`` contiguous or
    ``None``. Without a readout returns ``hs, cs [M, B, T, H]`` and the last
    state ``hN, cN [M, B, H]``; with one (``w_o [M, P, H]``, ``b_o [M, P]``)
    returns ``ys = w_o h + b_o [M, B, T, P]``, ``hN, cN`` (the outputs ``h`` then
    never go through memory). With a readout and ``target [M, B, T, P]``
    (last dimension contiguous, targets of no gradient) returns instead each
    sequence's ``sum_t sum_d (y - target)^2`` ``[M, B]``, ``hN, cN``: the
    differences stay inside for the backward pass. The kernel keeps everything
    the backward pass needs in one lane-layout buffer; the models are split over
    :func:`kernel_threads` threads (each model's numbers do not depend on it).
    """

    @staticmethod
    def forward(ctx, x, weight_ih, bias, weight_hh, weight_peephole, h0, c0, keep, w_o=None, b_o=None, p0=None, residual=False, target=None):  # type: ignore[override]
        if x.stride(-1) != 1:
            x = x.contiguous()
        M, B, T, _ = x.shape
        I = weight_ih.shape[-1]
        H = weight_hh.shape[-1]
        P = 0 if w_o is None else w_o.shape[1]
        feedback = p0 is not None
        p0 = p0.contiguous() if feedback else None
        lanes = lane_count()
        ws = [w.contiguous() if w is not None else None for w in (weight_ih, bias, weight_hh, weight_peephole, w_o, b_o)]
        h0, c0 = h0.contiguous(), c0.contiguous()
        hs = cs = ys = None
        if P:
            ys = x.new_empty(M, B, T, P)
        else:
            hs, cs = x.new_empty(M, B, T, H), x.new_empty(M, B, T, H)
        hN, cN = x.new_empty(M, B, H), x.new_empty(M, B, H)
        work = _SCRATCH.empty(x, (M, -(-B // lanes), T, I + 6 * H, lanes))
        sxm, sxb, sxt = x.stride()[:3]
        ctx.dims = (T, M, B, I, H, P, int(feedback), int(bool(residual)), 1, T)
        err, tg = None, (0, 0, 0, 0)
        if target is not None:
            if target.stride(-1) != 1:
                target = target.contiguous()
            err = x.new_empty(M, B)
            tg = (ptr(target), *target.stride()[:3])
        kernel().lane_fwd_mt(_parts(M), *ctx.dims, ptr(x), sxm, sxb, sxt, *map(ptr, (*ws, h0, c0, p0, keep, work, hs, cs, ys, hN, cN)), *tg, ptr(err))
        ctx.save_for_backward(work, ws[0], ws[2], ws[3], ws[4], c0, keep, ys if err is not None else None)
        ctx.set_materialize_grads(False)
        if err is not None:
            return err, hN, cN
        return (ys, hN, cN) if P else (hs, cs, hN, cN)

    @staticmethod
    def backward(ctx, *grads_out):  # type: ignore[override]
        work, w_ih, w_hh, w_p, w_o, c0, keep, ydiff = ctx.saved_tensors
        T, M, B, I, H, P, feedback = ctx.dims[:7]
        need = ctx.needs_input_grad
        grads_out = [g.contiguous() if g is not None else None for g in grads_out]
        d_err = None
        if ydiff is not None:
            d_err, d_hN, d_cN = grads_out
            d_ys = d_hs = d_cs = None
        elif P:
            d_ys, d_hN, d_cN = grads_out
            d_hs = d_cs = None
        else:
            d_hs, d_cs, d_hN, d_cN = grads_out
            d_ys = None
        dx = work.new_empty(M, B, T, I - P if feedback else I) if need[0] else None
        d_w_ih = torch.empty_like(w_ih) if need[1] else None
        d_bias = work.new_empty(M, 4 * H) if need[2] else None
        d_w_hh = torch.empty_like(w_hh) if need[3] else None
        d_peep = torch.empty_like(w_p) if w_p is not None and need[4] else None
        d_w_o = torch.empty_like(w_o) if P and need[8] else None
        d_b_o = work.new_empty(M, P) if P and need[9] else None
        dh0, dc0 = work.new_empty(M, B, H), work.new_empty(M, B, H)
        d_p0 = work.new_empty(M, B, P) if feedback and need[10] else None
        lanes = work.shape[-1]
        pointers = tuple(
            map(ptr, (work, w_ih, w_hh, w_p, w_o, c0, keep, d_hs, d_cs, d_ys, d_hN, d_cN,
                      dx, d_w_ih, d_bias, d_w_hh, d_peep, d_w_o, d_b_o, dh0, dc0, d_p0))
        )
        # each part of the models gets its own room for a group's gradients [T, 5H + P, lanes]
        n = _parts(M)
        room = _SCRATCH.empty(work, (n, T, 5 * H + P, lanes))
        kernel().lane_bwd_mt(n, *ctx.dims, *pointers, ptr(room), T * (5 * H + P), ptr(ydiff if d_err is not None else None), ptr(d_err))
        return dx, d_w_ih, d_bias, d_w_hh, d_peep, dh0, dc0, None, d_w_o, d_b_o, d_p0, None, None


def lane_layer(
    x: torch.Tensor,
    weight_ih: torch.Tensor,
    weight_hh: torch.Tensor,
    bias: torch.Tensor,
    weight_peephole: torch.Tensor | None,
    h: torch.Tensor,
    c: torch.Tensor,
    keep: torch.Tensor | None = None,
    readout: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> tuple[torch.Tensor, ...] | None:
    """The float32 layer in the lane kernel, or ``None`` where it does not apply.

    It does not for float64, without a kernel, off the CPU, and for batches of
    fewer than a quarter of a lane group (:func:`_lanes_pay`), where the
    per-sequence kernel is faster. Arguments as :func:`lstm_scan`;
    ``readout = (weight [M, P, H], bias [M, P])``. Returns ``(hs, cs, hN, cN)``,
    or with a readout ``(ys, hN, cN)``.
    """
    if not _lanes_apply(x):
        return None
    k = keep.contiguous() if keep is not None else None
    w_o, b_o = readout if readout is not None else (None, None)
    return _LaneLayer.apply(x, weight_ih, bias, weight_hh, weight_peephole, h, c, k, w_o, b_o)


def lane_sse(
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
    """Each sequence's ``sum_t sum_d (y - target)^2`` of a stack's readout, all in the lane kernel; ``None`` where it does not apply.

    Teacher-forced (``p0`` None): ``x [M, B, T, I]``, ``y = w_o h + b_o`` (plus
    the last ``P`` inputs where ``residual``). Free running: ``x`` is the
    non-pose part ``[M, B, T, I - P]`` and ``p0 [M, B, P]`` the first pose, as
    :func:`lstm_rollout`. ``target [M, B, T, P]``. Returns ``[M, B]``; neither the
    predictions nor their gradient go through memory as tensors. It does not
    apply where :func:`lane_layer` does not, nor to targets that need a gradient.
    """
    if not _lanes_apply(x):
        return None
    if target.requires_grad or target.dtype != x.dtype or target.device != x.device:
        return None
    M, B = x.shape[:2]
    zeros = x.new_zeros(M, B, weight_hh.shape[-1])
    w_o, b_o = readout
    err, _, _ = _LaneLayer.apply(x, weight_ih, bias, weight_hh, weight_peephole, zeros, zeros, None, w_o, b_o, p0, residual, target)
    return err


_KERNEL_THREADS: list[int | None] = [None]


def set_kernel_threads(n: int | None) -> None:
    """Sets how many threads the compiled kernel splits the models of a stack over.

    ``None`` (the default) is one. With ``n > 1`` a stack's models are split in
    ``n`` parts, one run by the calling thread and the others by worker threads
    that spin for up to 2 ms between calls (a training step calls the kernel
    twice within a millisecond), then sleep. Use it with
    ``torch.set_num_threads(1)``: torch's own pool spins after its operations
    too, and the two pools on the same cores cost more than they save. Each
    model's numbers do not depend on it.

    Examples:
        >>> set_kernel_threads(2); kernel_threads()
        2
        >>> set_kernel_threads(None); kernel_threads()
        1
    """
    if n is not None and (not isinstance(n, int) or isinstance(n, bool) or n < 1):
        raise ValueError(f"set_kernel_threads: n must be a positive int or None, got {n!r}")
    _KERNEL_THREADS[0] = n


def kernel_threads() -> int:
    """The threads the kernel uses now (see :func:`set_kernel_threads`)."""
    n = _KERNEL_THREADS[0]
    return 1 if n is None else n


def _parts(M: int) -> int:
    """In how many parts (threads) the lane kernel splits ``M`` models."""
    return max(1, min(kernel_threads(), M))


def _lanes_apply(x: torch.Tensor) -> bool:
    """Whether the lane kernel runs ``x [M, B, ..]``: float32 on the CPU with a kernel, and a batch for which the lanes pay."""
    return x.dtype == torch.float32 and _kernel_for(x) is not None and _lanes_pay(x.shape[1])


def _lanes_pay(batch: int) -> bool:
    """Whether ``batch`` sequences fill enough of a lane group for the lane kernel to beat the per-sequence one.

    Measured (``B`` sequences of 90 steps, forward and backward, 16 lanes): the
    per-sequence kernel takes 0.16 / 0.20 / 0.30 / 0.50 ms at B = 1 / 2 / 4 / 8,
    the lane kernel 0.26 / 0.26 / 0.27 / 0.28 ms.
    """
    return 4 * batch >= lane_count()


def _aligned_empty(like: torch.Tensor, shape: tuple[int, ...]) -> torch.Tensor:
    """An empty tensor whose data start on a 64-byte boundary (the lane kernels load whole vectors)."""
    n = math.prod(shape)
    flat = like.new_empty(n + 16)
    off = (-flat.data_ptr() % 64) // flat.element_size()
    return flat[off : off + n].view(shape)


_use_count = getattr(torch._C, "_storage_Use_Count", None)


class _ScratchPool:
    """Reuses the lane kernel's large scratch buffers once nothing refers to them any more.

    A training step allocates megabytes for the state the backward pass reads
    (``work``: 4.5 MB for 10 models of a batch of 16) and frees them when the
    graph goes; the allocator hands such blocks back to the system, and the
    next step pays for fresh pages (measured: a stack's forward and backward
    20 % slower). A buffer here is handed out again only when its storage has
    no user but the pool (``torch._C._storage_Use_Count``; without it, nothing
    is pooled), so a graph that is kept (``retain_graph``, or two graphs alive
    at once) keeps its own. At most ``max_bytes`` stay pooled; the least
    recently used free buffers go first.
    """

    def __init__(self, max_bytes: int = 256 << 20):
        self.max_bytes = max_bytes
        self._buffers: list[torch.Tensor] = []  # flat, most recently used last
        self._lock = threading.Lock()

    @staticmethod
    def _free(buf: torch.Tensor) -> bool:
        # the pool's tensor and the storage object made for asking are the only users
        return _use_count(buf.untyped_storage()._cdata) <= 2

    def empty(self, like: torch.Tensor, shape: tuple[int, ...]) -> torch.Tensor:
        """As :func:`_aligned_empty`, from a free pooled buffer of the same size where there is one."""
        n = math.prod(shape) + 16
        if _use_count is None or like.device.type != "cpu":
            return _aligned_empty(like, shape)
        with self._lock:
            found = next(
                (i for i in range(len(self._buffers) - 1, -1, -1)
                 if self._buffers[i].numel() == n and self._buffers[i].dtype == like.dtype and self._free(self._buffers[i])),
                None,
            )
            if found is None:
                buf = like.new_empty(n)
                self._buffers.append(buf)
                self._trim()
            else:
                buf = self._buffers.pop(found)
                self._buffers.append(buf)
        off = (-buf.data_ptr() % 64) // buf.element_size()
        return buf[off : off + n - 16].view(shape)

    def _trim(self) -> None:
        size = [b.numel() * b.element_size() for b in self._buffers]
        total = sum(size)
        keep = [True] * len(self._buffers)
        for i, b in enumerate(self._buffers):  # the least recently used free ones first
            if total <= self.max_bytes:
                break
            if self._free(b):
                keep[i] = False
                total -= size[i]
        for i in range(len(self._buffers)):  # then those in use (their graphs still free them)
            if total <= self.max_bytes:
                break
            if keep[i]:
                keep[i] = False
                total -= size[i]
        self._buffers = [b for b, k in zip(self._buffers, keep) if k]

    def clear(self) -> None:
        """Drops every pooled buffer."""
        with self._lock:
            self._buffers.clear()


_SCRATCH = _ScratchPool()
if hasattr(os, "register_at_fork"):  # a child must not inherit a lock another thread held
    os.register_at_fork(after_in_child=lambda: setattr(_SCRATCH, "_lock", threading.Lock()))


def _kernel_for(x: torch.Tensor):
    if x.device.type != "cpu" or x.dtype not in (torch.float32, torch.float64):
        return None
    return kernel()


def fused_lstm_scan(
    x: torch.Tensor,
    weight_ih: torch.Tensor,
    weight_hh: torch.Tensor,
    bias: torch.Tensor,
    weight_peephole: torch.Tensor | None,
    h: torch.Tensor,
    c: torch.Tensor,
    keep: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`lstm_scan` computed by a fused loop with a hand-written backward (same arguments and results).

    float32 batches that fill a lane group run in one call of the lane kernel
    (:func:`lane_layer`); otherwise the input projection of all steps is one
    matmul and the loops over time (forward and backward) run in the
    per-sequence C kernel, or without one in PyTorch with one small matmul per
    step. Each is several times faster than autograd over :func:`lstm_scan`'s
    loop at small batches.

    Examples:
        >>> M, B, T, I, H = 1, 2, 3, 4, 5
        >>> args = (torch.randn(M, B, T, I), torch.randn(M, 4 * H, I), torch.randn(M, 4 * H, H),
        ...     torch.randn(M, 4 * H), torch.randn(M, 3, H), torch.zeros(M, B, H), torch.zeros(M, B, H))
        >>> torch.allclose(fused_lstm_scan(*args)[0], lstm_scan(*args)[0], atol=1e-6)
        True
    """
    M, B, T, I = x.shape
    out = lane_layer(x, weight_ih, weight_hh, bias, weight_peephole, h, c, keep)
    if out is not None:
        return out
    if _kernel_for(x) is not None:
        # batch-major: the input projection is one bmm per model, and no permutes
        xp = torch.baddbmm(bias.unsqueeze(1), x.reshape(M, B * T, I), weight_ih.transpose(1, 2)).view(M, B, T, -1)
        k = keep.contiguous() if keep is not None else None
        hs, cs = _FusedScan.apply(xp, weight_hh, weight_peephole, h, c, k, True)
        return hs, cs, hs[:, :, -1], cs[:, :, -1]
    # time-major input projection [T, M, B, 4H] in one matmul
    xp = torch.matmul(x.permute(2, 0, 1, 3), weight_ih.transpose(1, 2)) + bias.unsqueeze(1)
    k = keep.permute(2, 0, 1, 3).contiguous() if keep is not None else None
    hs, cs = _FusedScan.apply(xp.contiguous(), weight_hh, weight_peephole, h, c, k)
    return hs.permute(1, 2, 0, 3), cs.permute(1, 2, 0, 3), hs[-1], cs[-1]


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
                of ``h`` (fused into the compiled kernel where it runs, so that the
                outputs never go through memory).

        Returns:
            ``(outputs [.., B, T, H], (h, c))`` with the state after the last step;
            ``[.., B, T, P]`` outputs with a readout.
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
        if readout is not None:
            if return_cells:
                raise ValueError("PeepholeLSTM: return_cells and readout exclude each other")
            w_o, b_o = readout
            if squeeze:
                w_o, b_o = w_o.unsqueeze(0), b_o.unsqueeze(0)
            if w_o.dim() != 3 or w_o.shape[0] != Mx or w_o.shape[2] != H or b_o.shape != w_o.shape[:2]:
                raise ValueError(
                    f"PeepholeLSTM: readout must be (weight [(M,) P, {H}], bias [(M,) P]), got "
                    f"{tuple(readout[0].shape)} and {tuple(readout[1].shape)}"
                )
        w_ih, w_hh, b, w_p = self._stacked()
        if readout is not None and not self.compile:
            fused = lane_layer(x, w_ih, w_hh, b, w_p, h, c, keep, (w_o, b_o))
            if fused is not None:
                y, hn, cn = fused
                return (y[0], (hn[0], cn[0])) if squeeze else (y, (hn, cn))
        if squeeze and w_p is None and keep is None and not return_cells:
            out, (hn, cn) = self._torch_lstm(x[0], h[0], c[0])
            return _apply_readout(out, readout), (hn, cn)
        fn = _compiled_scan() if self.compile else fused_lstm_scan
        out, cells, hn, cn = fn(x, w_ih, w_hh, b, w_p, h, c, keep)
        if squeeze:
            out, cells, hn, cn = out[0], cells[0], hn[0], cn[0]
        if return_cells:
            return out, cells, (hn, cn)  # type: ignore[return-value]
        return _apply_readout(out, readout), (hn, cn)

    def _torch_lstm(self, x: torch.Tensor, h: torch.Tensor, c: torch.Tensor):
        params = [self.weight_ih, self.weight_hh, self.bias, torch.zeros_like(self.bias)]
        out, hn, cn = torch.lstm(x, (h.unsqueeze(0), c.unsqueeze(0)), params, True, 1, 0.0, self.training, False, True)
        return out, (hn[0], cn[0])


def _apply_readout(out: torch.Tensor, readout: tuple[torch.Tensor, torch.Tensor] | None) -> torch.Tensor:
    """``weight h + bias`` of outputs ``[(M,) B, T, H]`` (weight ``[(M,) P, H]``); ``out`` without a readout."""
    if readout is None:
        return out
    w, b = readout
    if w.dim() == 2:
        return torch.nn.functional.linear(out, w, b)
    return torch.matmul(out, w.transpose(1, 2).unsqueeze(1)) + b[:, None, None, :]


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
) -> torch.Tensor:
    """Runs a stack of ``M`` peephole LSTMs + linear heads *free*: each step's pose input is the last prediction.

    The input of step t is ``[x_ctrl_t, p^_t]`` with ``p^_0 = p0`` and
    ``p^_{t+1} = W_out h_t + b_out (+ p^_t if residual)``; differentiable (autograd
    over the loop), used for the open-loop (multi-step) training loss.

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

    Returns:
        the predictions ``p^_1 .. p^_L``: ``[M, B, L, P]``.

    Examples:
        >>> M, B, L, H = 1, 2, 3, 5
        >>> lstm_rollout(torch.zeros(M, B, L, 13), torch.zeros(M, B, 6), torch.zeros(M, 4 * H, 19),
        ...     torch.zeros(M, 4 * H, H), torch.zeros(M, 4 * H), None, torch.zeros(M, 6, H),
        ...     torch.zeros(M, 6), True).shape
        torch.Size([1, 2, 3, 6])
    """
    M, B, L, Ic = x_ctrl.shape
    H = weight_hh.shape[-1]
    if _lanes_apply(x_ctrl):
        zeros = x_ctrl.new_zeros(M, B, H)
        ys, _, _ = _LaneLayer.apply(
            x_ctrl, weight_ih, bias, weight_hh, weight_peephole, zeros, zeros, None, head_weight, head_bias, p0, residual
        )
        return ys
    if _kernel_for(x_ctrl) is not None:  # float64, or a small batch
        xs_tm = torch.matmul(x_ctrl.permute(2, 0, 1, 3), weight_ih[..., :Ic].transpose(1, 2)) + bias.unsqueeze(1)
        w_rec = torch.cat([weight_hh, weight_ih[..., Ic:]], -1)
        ps = _FusedRollout.apply(xs_tm.contiguous(), p0, w_rec, weight_peephole, head_weight, head_bias, residual)
        return ps.permute(1, 2, 0, 3)
    xp = torch.baddbmm(bias.unsqueeze(1), x_ctrl.reshape(M, B * L, Ic), weight_ih[..., :Ic].transpose(1, 2))
    xs = xp.view(M, B, L, 4 * H).unbind(2)
    # one matmul per step for the recurrent and the pose input: [h, p] @ [W_hh, W_ip]^T
    w_rec = torch.cat([weight_hh, weight_ih[..., Ic:]], -1).transpose(1, 2)  # [M, H + P, 4H]
    w_out = head_weight.transpose(1, 2)
    b_out = head_bias.unsqueeze(1)
    if weight_peephole is not None:
        p_i = weight_peephole[:, 0].unsqueeze(1)
        p_f = weight_peephole[:, 1].unsqueeze(1)
        p_o = weight_peephole[:, 2].unsqueeze(1)
    h = x_ctrl.new_zeros(M, B, H)
    c = x_ctrl.new_zeros(M, B, H)
    p = p0
    outputs = []
    for t in range(L):
        gates = torch.baddbmm(xs[t], torch.cat([h, p], -1), w_rec)
        a_i, a_f, a_g, a_o = gates.chunk(4, dim=-1)
        if weight_peephole is not None:
            a_i = torch.addcmul(a_i, p_i, c)
            a_f = torch.addcmul(a_f, p_f, c)
        c = torch.addcmul(torch.sigmoid(a_f) * c, torch.sigmoid(a_i), torch.tanh(a_g))
        if weight_peephole is not None:
            a_o = torch.addcmul(a_o, p_o, c)
        h = torch.sigmoid(a_o) * torch.tanh(c)
        y = torch.baddbmm(b_out, h, w_out)
        p = p + y if residual else y
        outputs.append(p)
    return torch.stack(outputs, dim=2)


class _FusedRollout(torch.autograd.Function):
    """The loop of :func:`lstm_rollout` in the float64 kernel, with its hand-written backward through time."""

    @staticmethod
    def forward(ctx, xs, p0, w_rec, weight_peephole, head_weight, head_bias, residual):  # type: ignore[override]
        L, M, B, G4 = xs.shape
        H = G4 // 4
        P = p0.shape[-1]
        lib = kernel()
        p0, w_rec, head_weight, head_bias = p0.contiguous(), w_rec.contiguous(), head_weight.contiguous(), head_bias.contiguous()
        wp = weight_peephole.contiguous() if weight_peephole is not None else None
        gates = torch.empty_like(xs)
        hs, cs, tcs = (xs.new_empty(L, M, B, H) for _ in range(3))
        ps = xs.new_empty(L, M, B, P)
        fn = lib.rollout_fwd_f32 if xs.dtype == torch.float32 else lib.rollout_fwd_f64
        fn(L, M, B, H, P, int(bool(residual)), *map(ptr, (xs, p0, w_rec, wp, head_weight, head_bias, gates, hs, cs, tcs, ps)))
        ctx.residual = bool(residual)
        ctx.save_for_backward(gates, hs, cs, tcs, ps, p0, w_rec, wp, head_weight)
        return ps

    @staticmethod
    def backward(ctx, d_ps):  # type: ignore[override]
        gates, hs, cs, tcs, ps, p0, w_rec, wp, head_weight = ctx.saved_tensors
        L, M, B, G4 = gates.shape
        H = G4 // 4
        P = p0.shape[-1]
        lib = kernel()
        d_ps = d_ps.contiguous()
        da = torch.empty_like(gates)
        gps = torch.empty_like(ps)
        dh, dc = gates.new_zeros(M, B, H), gates.new_zeros(M, B, H)
        d_p0 = gates.new_zeros(M, B, P)
        fn = lib.rollout_bwd_f32 if gates.dtype == torch.float32 else lib.rollout_bwd_f64
        fn(L, M, B, H, P, int(ctx.residual), *map(ptr, (gates, cs, tcs, w_rec, wp, head_weight, d_ps, da, gps, dh, dc, d_p0)))
        zeros = gates.new_zeros(1, M, B, H)
        h_prev = torch.cat([zeros, hs[:-1]], 0)
        c_prev = torch.cat([zeros, cs[:-1]], 0)
        p_in = torch.cat([p0.unsqueeze(0), ps[:-1]], 0)
        inputs = torch.cat([h_prev, p_in], -1)  # [L, M, B, H + P]
        d_rec = torch.bmm(da.permute(1, 3, 0, 2).reshape(M, 4 * H, L * B), inputs.permute(1, 0, 2, 3).reshape(M, L * B, H + P))
        d_peep = None
        if wp is not None:
            d_peep = torch.stack(
                [(da[..., :H] * c_prev).sum((0, 2)), (da[..., H : 2 * H] * c_prev).sum((0, 2)), (da[..., 3 * H :] * cs).sum((0, 2))], 1
            )
        d_wo = torch.bmm(gps.permute(1, 3, 0, 2).reshape(M, P, L * B), hs.permute(1, 0, 2, 3).reshape(M, L * B, H))
        d_bo = gps.sum((0, 2))
        return da, d_p0, d_rec, d_peep, d_wo, d_bo, None
