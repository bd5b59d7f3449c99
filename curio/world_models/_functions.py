"""The autograd functions of the "native" backend: forward and hand-written backward in the compiled kernel.

All use the ``forward`` / ``setup_context`` form. Their tensors are checked
(:mod:`curio.world_models._native`) before they reach C. They run on CPU
tensors only and have no ``vmap`` rule: under ``torch.func`` transforms the
layer uses the "torch" backend. Eager calls take them; ``torch.compile`` and
meta tensors take the registered operators of :mod:`curio.world_models._ops`,
which run the same plain functions below (``lane_forward``, ``scan_backward``,
...; ``fake=True`` checks the arguments and allocates the outputs without
calling C).

- :class:`LaneLayer`: the whole float32 layer (input projection, recurrence,
  optional fused readout, optional fused squared error, every gradient), the
  sequences of a model in SIMD lane groups, the models of a stack split over
  the kernel's threads.
- :class:`SeqScan`: the recurrence on a precomputed input projection, one
  sequence at a time (float64, and float32 batches too small to fill lanes).
- :class:`SeqReadout`: :class:`SeqScan` with the input projection before it
  and the readout after it, one autograd node and one C call each way (a
  batch of one pays for every node of a graph and every ATen call).
- :class:`SeqRollout`: the free-running loop, one sequence at a time.
"""

from __future__ import annotations

from typing import Any

import torch

from . import _native
from ._scratch import SCRATCH

__all__ = [
    "LaneLayer", "SeqReadout", "SeqRollout", "SeqScan", "apply", "lane_backward", "lane_forward", "rollout_backward",
    "rollout_forward", "scan_backward", "scan_forward", "seq_readout_backward", "seq_readout_forward",
]


def apply(fn: type[torch.autograd.Function], *args: Any):
    """``fn.apply(*args)`` without its per-call signature binding (every argument is given; never under torch.func)."""
    return super(torch.autograd.Function, fn).apply(*args)  # type: ignore[misc]


class LaneLayer(torch.autograd.Function):
    """The float32 layer in the lane kernel.

    ``forward(x [M, B, T, I'], weight_ih, bias, weight_hh, weight_peephole, h0, c0,
    keep [M, B, T, 1] | None, w_o [M, P, H] | None, b_o [M, P] | None, p0 [M, B, P] | None,
    residual, target [M, B, T, P] | None, parts)``. Without a readout returns
    ``(hs, cs, hN, cN, work)``; with one ``(ys, hN, cN, work)``; with a target
    ``(err [M, B], hN, cN, work, ydiff)``, ``err`` each sequence's
    ``sum_t sum_d (y - target)^2``. Free running (``p0`` given) ``x`` holds the
    first ``I - P`` features; the pose input of each step is the last prediction.
    ``work`` (and ``ydiff``) are what the backward pass reads.
    """

    @staticmethod
    def forward(x, weight_ih, bias, weight_hh, weight_peephole, h0, c0, keep, w_o, b_o, p0, residual, target, parts):  # type: ignore[override]
        out, aux, hN, cN, work = lane_forward(x, weight_ih, bias, weight_hh, weight_peephole, h0, c0, keep, w_o, b_o, p0, residual, target, parts)
        if target is not None:
            return out, hN, cN, work, aux
        return (out, hN, cN, work) if w_o is not None else (out, aux, hN, cN, work)

    @staticmethod
    def setup_context(ctx: Any, inputs: tuple, output: tuple) -> None:
        x, w_ih, _, w_hh, w_p, _, c0, keep, w_o, _, p0, residual, target, parts = inputs
        work = output[3] if (w_o is not None) else output[4]
        ydiff = output[4] if target is not None else None
        M, B, T, _ = x.shape
        H = w_hh.shape[-1]
        P = 0 if w_o is None else w_o.shape[1]
        ctx.dims = (T, M, B, w_ih.shape[-1], H, P, int(p0 is not None), int(bool(residual)))
        ctx.parts = parts
        ctx.mode = "sse" if target is not None else ("readout" if P else "states")
        ctx.mark_non_differentiable(*(t for t in (work, ydiff) if t is not None))
        ctx.save_for_backward(work, w_ih, w_hh, w_p, w_o, c0, keep, ydiff)
        ctx.set_materialize_grads(False)

    @staticmethod
    def backward(ctx: Any, *grads_out):  # type: ignore[override]
        work, w_ih, w_hh, w_p, w_o, c0, keep, ydiff = ctx.saved_tensors
        if ctx.mode == "sse":
            d_out, d_hN, d_cN = grads_out[:3]
            d_aux = None
        elif ctx.mode == "readout":
            (d_out, d_hN, d_cN), d_aux = grads_out[:3], None
        else:
            d_out, d_aux, d_hN, d_cN = grads_out[:4]
        need = ctx.needs_input_grad
        dx, d_w_ih, d_bias, d_w_hh, d_peep, dh0, dc0, d_w_o, d_b_o, d_p0 = lane_backward(
            ctx.parts, ctx.dims, ctx.mode, (need[0], need[1], need[2], need[3], need[4], need[8], need[9], need[10]),
            work, w_ih, w_hh, w_p, w_o, c0, keep, ydiff, d_out, d_aux, d_hN, d_cN,
        )
        return dx, d_w_ih, d_bias, d_w_hh, d_peep, dh0, dc0, None, d_w_o, d_b_o, d_p0, None, None, None


def lane_forward(x, weight_ih, bias, weight_hh, weight_peephole, h0, c0, keep, w_o, b_o, p0, residual, target, parts,
                 *, fake: bool = False) -> tuple[torch.Tensor | None, ...]:
    """The lane kernel's forward pass (:class:`LaneLayer`): ``(out, aux, hN, cN, work)``.

    ``(hs, cs)`` without a readout, ``(ys, None)`` with one, ``(err, ydiff)``
    with a target. ``fake``: the tensors only describe shapes (fake or meta
    tensors): the outputs are allocated and every argument checked, C never called.
    """
    M, B, T, _ = x.shape
    I = weight_ih.shape[-1]
    H = weight_hh.shape[-1]
    P = 0 if w_o is None else w_o.shape[1]
    feedback = p0 is not None
    lanes = _native.lane_count()
    if not lanes:
        raise RuntimeError(f"the native backend is unavailable: {_native.kernel_status()[1]}")
    hs = cs = ys = err = None
    if P:
        ys = x.new_empty(M, B, T, P)
    else:
        hs, cs = x.new_empty(M, B, T, H), x.new_empty(M, B, T, H)
    hN, cN = x.new_empty(M, B, H), x.new_empty(M, B, H)
    shape = (M, -(-B // lanes), T, I + 6 * H, lanes)
    work = x.new_empty(shape) if fake else SCRATCH.empty(x, shape)
    if target is not None:
        err = x.new_empty(M, B)
    dims = (T, M, B, I, H, P, int(feedback), int(bool(residual)))
    _native.lane_forward_call(parts, dims, x, weight_ih, bias, weight_hh, weight_peephole, w_o, b_o, h0, c0, p0, keep,
                              work, hs, cs, ys, hN, cN, target, err, fake=fake)
    if err is not None:
        return err, ys, hN, cN, work
    return (ys, None, hN, cN, work) if P else (hs, cs, hN, cN, work)


def lane_backward(parts: int, dims: tuple[int, ...], mode: str, need: tuple[bool, ...], work, w_ih, w_hh, w_p, w_o, c0, keep,
                  ydiff, d_out, d_aux, d_hN, d_cN, *, fake: bool = False) -> tuple[torch.Tensor | None, ...]:
    """The lane kernel's backward pass: ``(dx, d_weight_ih, d_bias, d_weight_hh, d_peephole, dh0, dc0, d_head_weight, d_head_bias, d_p0)``.

    ``mode``: ``"states"`` (``d_out, d_aux`` are the gradients of ``hs, cs``),
    ``"readout"`` (``d_out`` of ``ys``) or ``"sse"`` (``d_out`` of ``err``);
    ``need``: which of ``x, weight_ih, bias, weight_hh, weight_peephole,
    head_weight, head_bias, p0`` want a gradient (the others come back None;
    ``dh0, dc0`` always come). Any gradient may be None (no gradient flowed).
    """
    T, M, B, I, H, P, feedback, _ = dims
    c = [t.contiguous() if t is not None else None for t in (d_out, d_aux, d_hN, d_cN)]
    d_out, d_aux, d_hN, d_cN = c
    d_err = d_ys = d_hs = d_cs = None
    if mode == "sse":
        d_err = d_out
        if d_err is None:
            ydiff = None
    elif mode == "readout":
        d_ys = d_out
    else:
        d_hs, d_cs = d_out, d_aux
    n_x, n_ih, n_b, n_hh, n_p, n_o, n_bo, n_p0 = need
    dx = work.new_empty(M, B, T, I - P if feedback else I) if n_x else None
    d_w_ih = torch.empty_like(w_ih) if n_ih else None
    d_bias = work.new_empty(M, 4 * H) if n_b else None
    d_w_hh = torch.empty_like(w_hh) if n_hh else None
    d_peep = torch.empty_like(w_p) if w_p is not None and n_p else None
    d_w_o = torch.empty_like(w_o) if P and n_o else None
    d_b_o = work.new_empty(M, P) if P and n_bo else None
    dh0, dc0 = work.new_empty(M, B, H), work.new_empty(M, B, H)
    d_p0 = work.new_empty(M, B, P) if feedback and n_p0 else None
    lanes = work.shape[-1]
    n = max(1, min(parts, M))
    shape = (n, T, 5 * H + P, lanes)
    room = work.new_empty(shape) if fake else SCRATCH.empty(work, shape)
    _native.lane_backward_call(n, dims, work, w_ih, w_hh, w_p, w_o, c0, keep, d_hs, d_cs, d_ys, d_hN, d_cN,
                               dx, d_w_ih, d_bias, d_w_hh, d_peep, d_w_o, d_b_o, dh0, dc0, d_p0, room, ydiff, d_err, fake=fake)
    return dx, d_w_ih, d_bias, d_w_hh, d_peep, dh0, dc0, d_w_o, d_b_o, d_p0


def scan_forward(xp, w_hh, w_p, h0, c0, keep, *, fake: bool = False) -> tuple[torch.Tensor, ...]:
    """The native recurrence on ``xp`` ``[M, B, T, 4H]``: ``(hs, cs, gates, tcs)``."""
    M, B, T, G4 = xp.shape
    H = G4 // 4
    hs, cs, tcs = (xp.new_empty(M, B, T, H) for _ in range(3))
    gates = torch.empty_like(xp)
    _native.scan_forward_call((T, M, B, H), xp, w_hh, w_p, h0, c0, keep, gates, hs, cs, tcs, fake=fake)
    return hs, cs, gates, tcs


def scan_backward(gates, hs, cs, tcs, w_hh, w_p, h0, c0, keep, d_hs, d_cs, *, fake: bool = False) -> tuple[torch.Tensor | None, ...]:
    """The native recurrence's backward: ``(d_xp, d_w_hh, d_peep, dh0, dc0)`` from ``d_hs``, ``d_cs`` (either may be None)."""
    M, B, T, G4 = gates.shape
    H = G4 // 4
    d_hs = d_hs.contiguous() if d_hs is not None else None
    d_cs = d_cs.contiguous() if d_cs is not None else None
    da = torch.empty_like(gates)
    dh, dc = gates.new_zeros(M, B, H), gates.new_zeros(M, B, H)
    d_w_hh = torch.zeros_like(w_hh)
    d_peep = torch.zeros_like(w_p) if w_p is not None else None
    _native.scan_backward_call((T, M, B, H), gates, cs, tcs, w_hh, w_p, c0, keep, d_hs, d_cs, hs, h0, da, dh, dc, d_w_hh, d_peep,
                               fake=fake)
    return da, d_w_hh, d_peep, dh, dc


class SeqScan(torch.autograd.Function):
    """The recurrence of :func:`lstm_scan` on ``xp = W_ih x + b`` ``[M, B, T, 4H]``, one sequence at a time in C.

    ``forward(xp, weight_hh, weight_peephole, h0, c0, keep [M, B, T, 1] | None)``
    returns ``(hs, cs, gates, tcs)`` (``[M, B, T, .]``; the last two are saved state).
    """

    @staticmethod
    def forward(xp, weight_hh, weight_peephole, h0, c0, keep):  # type: ignore[override]
        return scan_forward(xp, weight_hh, weight_peephole, h0, c0, keep)

    @staticmethod
    def setup_context(ctx: Any, inputs: tuple, output: tuple) -> None:
        _, w_hh, w_p, h0, c0, keep = inputs
        hs, cs, gates, tcs = output
        ctx.mark_non_differentiable(gates, tcs)
        ctx.save_for_backward(gates, hs, cs, tcs, w_hh, w_p, h0, c0, keep)
        ctx.set_materialize_grads(False)

    @staticmethod
    def backward(ctx: Any, d_hs, d_cs, _dg=None, _dt=None):  # type: ignore[override]
        gates, hs, cs, tcs, w_hh, w_p, h0, c0, keep = ctx.saved_tensors
        return (*scan_backward(gates, hs, cs, tcs, w_hh, w_p, h0, c0, keep, d_hs, d_cs), None)


class SeqReadout(torch.autograd.Function):
    """``lstm_layer``'s per-sequence path with a readout, as one autograd node.

    ``forward(x [M, B, T, I], weight_ih, weight_hh, bias, weight_peephole, h0, c0,
    keep [M, B, T, 1] | None, w_o, b_o)`` returns ``(ys [M, B, T, P], hN, cN, hs, cs,
    gates, tcs)`` (the last four are saved state); the weights either carry the
    leading ``[M]`` or, for a single model (``M = 1``), not (the same memory to
    C; their gradients come back in the weights' own shapes, and ``ys``, ``hN``
    and ``cN`` without the ``[M]``).

    The input projection, the scan and the readout run in one C call
    (``seq_fwd_*``), and the whole backward pass in another (``seq_bwd_*``):
    a batch of one pays for every graph node and every ATen call, which cost
    it more than its arithmetic. The numbers are those of the composite (the
    projection by ``baddbmm``, the C scan, the readout by ``matmul``) up to
    rounding: the sums run in another order.
    """

    @staticmethod
    def forward(x, weight_ih, weight_hh, bias, weight_peephole, h0, c0, keep, w_o, b_o):  # type: ignore[override]
        return seq_readout_forward(x, weight_ih, weight_hh, bias, weight_peephole, h0, c0, keep, w_o, b_o)

    @staticmethod
    def setup_context(ctx: Any, inputs: tuple, output: tuple) -> None:
        x, w_ih, w_hh, _, w_p, h0, c0, keep, w_o, _ = inputs
        _, _, _, hs, cs, gates, tcs = output
        ctx.single = w_ih.dim() == 2
        ctx.mark_non_differentiable(hs, cs, gates, tcs)
        ctx.save_for_backward(x, w_ih, w_hh, w_p, h0, c0, keep, w_o, hs, cs, gates, tcs)
        ctx.set_materialize_grads(False)

    @staticmethod
    def backward(ctx: Any, d_ys, d_hN, d_cN, *_):  # type: ignore[override]
        return seq_readout_backward(ctx.needs_input_grad, *ctx.saved_tensors, d_ys, d_hN, d_cN)


def seq_readout_forward(x, weight_ih, weight_hh, bias, weight_peephole, h0, c0, keep, w_o, b_o, *, fake: bool = False) -> tuple[torch.Tensor, ...]:
    """:class:`SeqReadout`'s forward pass, one C call: ``(ys, hN, cN, hs, cs, gates, tcs)``."""
    M, B, T, I = x.shape
    ws = [t.contiguous() if t is not None else None for t in (weight_ih, bias, weight_hh, weight_peephole, w_o, b_o)]
    return _native.seq_forward_call((T, M, B, I, weight_hh.shape[-1], w_o.shape[-2]), x.contiguous(), *ws[:4], h0, c0, keep, *ws[4:],
                                    fake=fake)


def seq_readout_backward(need, x, w_ih, w_hh, w_p, h0, c0, keep, w_o, hs, cs, gates, tcs, d_ys, d_hN, d_cN, *,
                         fake: bool = False) -> tuple[torch.Tensor | None, ...]:
    """:class:`SeqReadout`'s backward pass, one C call: the gradients of its ten inputs (``need``: which want one)."""
    M, B, T, I = x.shape
    ins = [t.contiguous() if t is not None else None for t in (x, w_ih, w_hh, w_p, h0, c0, keep, w_o, gates, hs, cs, tcs, d_ys, d_hN, d_cN)]
    dx, d_w_ih, d_bias, d_w_hh, d_peep, dh0, dc0, d_w_o, d_b_o = _native.seq_backward_call(
        (T, M, B, I, w_hh.shape[-1], w_o.shape[-2]), *ins, bool(need[0]), fake=fake
    )
    return (dx, d_w_ih if need[1] else None, d_w_hh if need[2] else None, d_bias if need[3] else None, d_peep if need[4] else None,
            dh0 if need[5] else None, dc0 if need[6] else None, None, d_w_o if need[8] else None, d_b_o if need[9] else None)


class SeqRollout(torch.autograd.Function):
    """The loop of :func:`lstm_rollout` on time-major ``xs = W_ic x_ctrl + b`` ``[L, M, B, 4H]``, in C.

    ``forward(xs, p0 [M, B, P], w_rec [M, 4H, H + P], weight_peephole, head_weight, head_bias, residual)``
    returns ``(ps [L, M, B, P], gates, hs, cs, tcs)`` (the last four are saved state).
    """

    @staticmethod
    def forward(xs, p0, w_rec, weight_peephole, head_weight, head_bias, residual):  # type: ignore[override]
        return rollout_forward(xs, p0, w_rec, weight_peephole, head_weight, head_bias, residual)

    @staticmethod
    def setup_context(ctx: Any, inputs: tuple, output: tuple) -> None:
        _, p0, w_rec, w_p, head_weight, _, residual = inputs
        ps, gates, hs, cs, tcs = output
        ctx.residual = bool(residual)
        ctx.mark_non_differentiable(gates, hs, cs, tcs)
        ctx.save_for_backward(gates, hs, cs, tcs, ps, p0, w_rec, w_p, head_weight)

    @staticmethod
    def backward(ctx: Any, d_ps, *_):  # type: ignore[override]
        return (*rollout_backward(ctx.residual, *ctx.saved_tensors, d_ps), None)


def rollout_forward(xs, p0, w_rec, weight_peephole, head_weight, head_bias, residual, *, fake: bool = False) -> tuple[torch.Tensor, ...]:
    """:class:`SeqRollout`'s forward pass: ``(ps, gates, hs, cs, tcs)``."""
    L, M, B, G4 = xs.shape
    H = G4 // 4
    P = p0.shape[-1]
    gates = torch.empty_like(xs)
    hs, cs, tcs = (xs.new_empty(L, M, B, H) for _ in range(3))
    ps = xs.new_empty(L, M, B, P)
    _native.rollout_forward_call((L, M, B, H, P), bool(residual), xs, p0, w_rec, weight_peephole, head_weight, head_bias,
                                 gates, hs, cs, tcs, ps, fake=fake)
    return ps, gates, hs, cs, tcs


def rollout_backward(residual, gates, hs, cs, tcs, ps, p0, w_rec, wp, head_weight, d_ps, *, fake: bool = False) -> tuple[torch.Tensor | None, ...]:
    """:class:`SeqRollout`'s backward pass: ``(d_xs, d_p0, d_w_rec, d_peephole, d_head_weight, d_head_bias)``."""
    L, M, B, G4 = gates.shape
    H = G4 // 4
    P = p0.shape[-1]
    d_ps = d_ps.contiguous() if d_ps is not None else torch.zeros_like(ps)
    da = torch.empty_like(gates)
    gps = torch.empty_like(ps)
    dh, dc = gates.new_zeros(M, B, H), gates.new_zeros(M, B, H)
    d_p0 = gates.new_zeros(M, B, P)
    _native.rollout_backward_call((L, M, B, H, P), bool(residual), gates, cs, tcs, w_rec, wp, head_weight, d_ps, da, gps, dh, dc, d_p0,
                                  fake=fake)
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
    return da, d_p0, d_rec, d_peep, d_wo, d_bo
