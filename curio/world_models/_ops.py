"""The native kernel as registered torch operators (``torch.ops.curio.*``): what ``torch.compile`` and meta tensors see.

Each forward/backward pair of :mod:`curio.world_models._functions` is one
``torch.library.custom_op`` pair in the ``curio`` namespace, with a fake
implementation (exact output shapes and dtypes, every argument checked by
:mod:`curio.world_models._native` with ``fake=True``, no call into C) and an
autograd rule whose backward calls the backward operator:

- ``curio::lane_forward`` / ``curio::lane_backward``: the float32 lane kernel
  (:class:`~curio.world_models._functions.LaneLayer`);
- ``curio::scan_forward`` / ``curio::scan_backward``: the per-sequence recurrence
  (:class:`~curio.world_models._functions.SeqScan`);
- ``curio::seq_readout_forward`` / ``curio::seq_readout_backward``: projection,
  recurrence and readout as one node (:class:`~curio.world_models._functions.SeqReadout`);
- ``curio::rollout_forward`` / ``curio::rollout_backward``: the free-running loop
  (:class:`~curio.world_models._functions.SeqRollout`).

An operator runs the same function as its autograd Function, so both give the
same numbers bit for bit. Which one a call takes (:func:`use_ops`): eager calls
on plain CPU tensors keep the autograd Functions (the dispatcher's cost to a
batch of one: the ``peephole native ops`` rows of
``scripts/bench_world_model.py``); while ``torch.compile`` traces, under a dispatch mode
(fake tensors, ``make_fx``) and on meta or fake tensors, the operators run.

Optional tensors are ``Tensor?`` in the schemas; an operator cannot return
``None``, so an output that does not exist (no peepholes, a gradient not
asked for) comes back as an empty ``[0]`` tensor and the wrappers below turn it
into ``None``. No output aliases an input or another output (``work`` is a
buffer of the scratch pool, aliasing nothing the caller holds).

Examples:
    >>> import torch
    >>> from curio.world_models import PeepholeLSTM, available_backends
    >>> layer = PeepholeLSTM(19, 10, backend="native", device="meta")
    >>> if available_backends()["native"] == "available":  # shapes without data, through the fake kernels
    ...     out, (h, c) = layer(torch.empty(16, 9, 19, device="meta"))
    ... else:
    ...     out, h = torch.empty(16, 9, 10, device="meta"), torch.empty(16, 10, device="meta")
    >>> out.shape, h.shape, out.device.type
    (torch.Size([16, 9, 10]), torch.Size([16, 10]), 'meta')
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from typing import Any

import torch
from torch import Tensor

from . import _functions as F
from ._backends import kernel_threads

__all__ = ["eager_ops", "lane_layer", "seq_readout", "seq_rollout", "seq_scan", "use_ops"]

_EAGER_OPS = [False]


@contextlib.contextmanager
def eager_ops(enabled: bool = True) -> Iterator[None]:
    """Routes eager calls through the operators too (``scripts/bench_world_model.py`` measures both; not thread-safe)."""
    before = _EAGER_OPS[0]
    _EAGER_OPS[0] = bool(enabled)
    try:
        yield
    finally:
        _EAGER_OPS[0] = before


def use_ops(x: Tensor) -> bool:
    """Whether a native call on ``x`` goes through the registered operators rather than the autograd Functions.

    True while ``torch.compile`` traces, under any dispatch mode (fake tensor
    mode, ``make_fx``), for a tensor that is not a plain CPU tensor (meta, fake),
    and inside :func:`eager_ops`.
    """
    return (
        type(x) is not torch.Tensor
        or not x.is_cpu  # (x.device.type costs 8 times as much)
        or _EAGER_OPS[0]
        or torch.compiler.is_compiling()
        or torch._C._len_torch_dispatch_stack() > 0
    )


def _none0(t: Tensor | None, like: Tensor) -> Tensor:
    """``t``, or an empty ``[0]`` tensor standing for None in an operator's outputs."""
    return like.new_empty(0) if t is None else t


def _own(outs: Sequence[Tensor | None], ins: Sequence[object]) -> tuple[Tensor | None, ...]:
    """``outs`` with any that shares storage with an input or an earlier output cloned (an operator's outputs alias nothing)."""
    seen = {t.untyped_storage()._cdata for t in ins if isinstance(t, Tensor) and t.numel()}
    res = []
    for t in outs:
        if t is not None and t.numel():
            key = t.untyped_storage()._cdata
            if key in seen:
                t = t.clone()
                key = t.untyped_storage()._cdata
            seen.add(key)
        res.append(t)
    return tuple(res)


# ------------------------------------------------------------------------------------------ lane kernel
def _lane_forward(x, weight_ih, bias, weight_hh, weight_peephole, h0, c0, keep, head_weight, head_bias, p0, residual, target,
                  fake: bool) -> tuple[Tensor, ...]:
    out, aux, hN, cN, work = F.lane_forward(x, weight_ih, bias, weight_hh, weight_peephole, h0, c0, keep, head_weight, head_bias,
                                            p0, residual, target, 1 if fake else kernel_threads(), fake=fake)
    return out, _none0(aux, x), hN, cN, work


@torch.library.custom_op("curio::lane_forward", mutates_args=(), device_types="cpu")
def lane_forward_op(
    x: Tensor, weight_ih: Tensor, bias: Tensor, weight_hh: Tensor, weight_peephole: Tensor | None, h0: Tensor, c0: Tensor,
    keep: Tensor | None, head_weight: Tensor | None, head_bias: Tensor | None, p0: Tensor | None, residual: bool,
    target: Tensor | None,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """The lane kernel's forward pass: ``(out, aux, hN, cN, work)``.

    ``(hs, cs, ..)`` without a head, ``(ys, [0], ..)`` with one, ``(err, ydiff, ..)``
    with a target (:func:`curio.world_models._functions.lane_forward`).
    """
    return _lane_forward(x, weight_ih, bias, weight_hh, weight_peephole, h0, c0, keep, head_weight, head_bias, p0, residual, target, False)


@lane_forward_op.register_fake
def _(x, weight_ih, bias, weight_hh, weight_peephole, h0, c0, keep, head_weight, head_bias, p0, residual, target):
    return _lane_forward(x, weight_ih, bias, weight_hh, weight_peephole, h0, c0, keep, head_weight, head_bias, p0, residual, target, True)


def _lane_mode(head_weight: Tensor | None, target: Tensor | None) -> str:
    return "sse" if target is not None else ("readout" if head_weight is not None else "states")


def _lane_backward(work, weight_ih, weight_hh, weight_peephole, head_weight, c0, keep, ydiff, grad_out, grad_aux, grad_hN, grad_cN,
                   feedback, residual, sse, needs, fake: bool) -> tuple[Tensor, ...]:
    if len(needs) != 8:
        raise ValueError(f"curio::lane_backward: needs must hold 8 flags, got {len(needs)}")
    M, _, T = work.shape[:3]
    B, H, I = c0.shape[1], weight_hh.shape[-1], weight_ih.shape[-1]
    P = 0 if head_weight is None else head_weight.shape[1]
    mode = "states" if not P else ("sse" if sse else "readout")
    dims = (T, M, B, I, H, P, int(feedback), int(residual))
    res = F.lane_backward(1 if fake else kernel_threads(), dims, mode, tuple(bool(n) for n in needs), work, weight_ih, weight_hh,
                          weight_peephole, head_weight, c0, keep, ydiff, grad_out, grad_aux, grad_hN, grad_cN, fake=fake)
    return tuple(_none0(t, work) for t in res)


@torch.library.custom_op("curio::lane_backward", mutates_args=(), device_types="cpu")
def lane_backward_op(
    work: Tensor, weight_ih: Tensor, weight_hh: Tensor, weight_peephole: Tensor | None, head_weight: Tensor | None, c0: Tensor,
    keep: Tensor | None, ydiff: Tensor | None, grad_out: Tensor | None, grad_aux: Tensor | None, grad_hN: Tensor | None,
    grad_cN: Tensor | None, feedback: bool, residual: bool, sse: bool, needs: list[bool],
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
    """The lane kernel's backward pass: ``(dx, d_weight_ih, d_bias, d_weight_hh, d_peephole, dh0, dc0, d_head_weight, d_head_bias, d_p0)``.

    ``needs``: which of ``x, weight_ih, bias, weight_hh, weight_peephole,
    head_weight, head_bias, p0`` want a gradient; the others are ``[0]``.
    """
    return _lane_backward(work, weight_ih, weight_hh, weight_peephole, head_weight, c0, keep, ydiff, grad_out, grad_aux, grad_hN,
                          grad_cN, feedback, residual, sse, needs, False)


@lane_backward_op.register_fake
def _(work, weight_ih, weight_hh, weight_peephole, head_weight, c0, keep, ydiff, grad_out, grad_aux, grad_hN, grad_cN, feedback,
      residual, sse, needs):
    return _lane_backward(work, weight_ih, weight_hh, weight_peephole, head_weight, c0, keep, ydiff, grad_out, grad_aux, grad_hN,
                          grad_cN, feedback, residual, sse, needs, True)


def _lane_setup(ctx: Any, inputs: tuple, output: tuple) -> None:
    _, w_ih, _, w_hh, w_p, _, c0, keep, w_o, _, p0, residual, target = inputs
    _, aux, _, _, work = output
    mode = _lane_mode(w_o, target)
    ctx.mode, ctx.feedback, ctx.residual = mode, p0 is not None, bool(residual)
    ctx.mark_non_differentiable(work, *(() if mode == "states" else (aux,)))
    ctx.save_for_backward(work, w_ih, w_hh, w_p, w_o, c0, keep, aux if mode == "sse" else None)
    ctx.set_materialize_grads(False)


def _lane_grad(ctx: Any, d_out, d_aux, d_hN, d_cN, _d_work):
    work, w_ih, w_hh, w_p, w_o, c0, keep, ydiff = ctx.saved_tensors
    need = ctx.needs_input_grad
    sel = [need[0], need[1], need[2], need[3], need[4] and w_p is not None, need[8] and w_o is not None, need[9] and w_o is not None,
           need[10] and ctx.feedback]
    res = torch.ops.curio.lane_backward(work, w_ih, w_hh, w_p, w_o, c0, keep, ydiff, d_out, d_aux if ctx.mode == "states" else None,
                                        d_hN, d_cN, ctx.feedback, ctx.residual, ctx.mode == "sse", sel)
    dx, d_w_ih, d_bias, d_w_hh, d_peep, dh0, dc0, d_w_o, d_b_o, d_p0 = res
    g = [dx, d_w_ih, d_bias, d_w_hh, d_peep]
    g = [t if s else None for t, s in zip(g, sel[:5])]
    return (*g, dh0 if need[5] else None, dc0 if need[6] else None, None, d_w_o if sel[5] else None, d_b_o if sel[6] else None,
            d_p0 if sel[7] else None, None, None)


lane_forward_op.register_autograd(_lane_grad, setup_context=_lane_setup)


def lane_layer(x, w_ih, b, w_hh, w_p, h0, c0, keep, w_o, b_o, p0, residual, target) -> tuple[Tensor, ...]:
    """:class:`~curio.world_models._functions.LaneLayer`'s outputs (its layout, less ``parts``), by the operator where :func:`use_ops`."""
    if not use_ops(x):
        return F.apply(F.LaneLayer, x, w_ih, b, w_hh, w_p, h0, c0, keep, w_o, b_o, p0, residual, target, kernel_threads())
    out, aux, hN, cN, work = torch.ops.curio.lane_forward(x, w_ih, b, w_hh, w_p, h0, c0, keep, w_o, b_o, p0, bool(residual), target)
    if target is not None:
        return out, hN, cN, work, aux
    return (out, hN, cN, work) if w_o is not None else (out, aux, hN, cN, work)


# ------------------------------------------------------------------------------------------ per-sequence scan
@torch.library.custom_op("curio::scan_forward", mutates_args=(), device_types="cpu")
def scan_forward_op(xp: Tensor, weight_hh: Tensor, weight_peephole: Tensor | None, h0: Tensor, c0: Tensor,
                    keep: Tensor | None) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The per-sequence recurrence on ``xp = W_ih x + b`` ``[M, B, T, 4H]``: ``(hs, cs, gates, tcs)``."""
    return F.scan_forward(xp, weight_hh, weight_peephole, h0, c0, keep)


@scan_forward_op.register_fake
def _(xp, weight_hh, weight_peephole, h0, c0, keep):
    return F.scan_forward(xp, weight_hh, weight_peephole, h0, c0, keep, fake=True)


def _scan_backward(gates, hs, cs, tcs, weight_hh, weight_peephole, h0, c0, keep, grad_hs, grad_cs, fake: bool):
    res = F.scan_backward(gates, hs, cs, tcs, weight_hh, weight_peephole, h0, c0, keep, grad_hs, grad_cs, fake=fake)
    return tuple(_none0(t, gates) for t in res)


@torch.library.custom_op("curio::scan_backward", mutates_args=(), device_types="cpu")
def scan_backward_op(
    gates: Tensor, hs: Tensor, cs: Tensor, tcs: Tensor, weight_hh: Tensor, weight_peephole: Tensor | None, h0: Tensor, c0: Tensor,
    keep: Tensor | None, grad_hs: Tensor | None, grad_cs: Tensor | None,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """The recurrence's backward pass: ``(d_xp, d_weight_hh, d_peephole ([0] without), dh0, dc0)``."""
    return _scan_backward(gates, hs, cs, tcs, weight_hh, weight_peephole, h0, c0, keep, grad_hs, grad_cs, False)


@scan_backward_op.register_fake
def _(gates, hs, cs, tcs, weight_hh, weight_peephole, h0, c0, keep, grad_hs, grad_cs):
    return _scan_backward(gates, hs, cs, tcs, weight_hh, weight_peephole, h0, c0, keep, grad_hs, grad_cs, True)


def _scan_grad(ctx: Any, d_hs, d_cs, _dg, _dt):
    gates, hs, cs, tcs, w_hh, w_p, h0, c0, keep = ctx.saved_tensors
    d_xp, d_w_hh, d_peep, dh0, dc0 = torch.ops.curio.scan_backward(gates, hs, cs, tcs, w_hh, w_p, h0, c0, keep, d_hs, d_cs)
    return d_xp, d_w_hh, d_peep if w_p is not None else None, dh0, dc0, None


scan_forward_op.register_autograd(_scan_grad, setup_context=F.SeqScan.setup_context)  # the same saved state as the Function


def seq_scan(xp, w_hh, w_p, h0, c0, keep) -> tuple[Tensor, ...]:
    """:class:`~curio.world_models._functions.SeqScan`'s outputs, by the operator where :func:`use_ops`."""
    if not use_ops(xp):
        return F.apply(F.SeqScan, xp, w_hh, w_p, h0, c0, keep)
    return torch.ops.curio.scan_forward(xp, w_hh, w_p, h0, c0, keep)


# ------------------------------------------------------------------------------------------ scan with its readout
@torch.library.custom_op("curio::seq_readout_forward", mutates_args=(), device_types="cpu")
def seq_readout_forward_op(
    x: Tensor, weight_ih: Tensor, weight_hh: Tensor, bias: Tensor, weight_peephole: Tensor | None, h0: Tensor, c0: Tensor,
    keep: Tensor | None, head_weight: Tensor, head_bias: Tensor,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Projection, per-sequence recurrence and readout: ``(ys, hN, cN, hs, cs, gates, tcs)``."""
    return F.seq_readout_forward(x, weight_ih, weight_hh, bias, weight_peephole, h0, c0, keep, head_weight, head_bias)


@seq_readout_forward_op.register_fake
def _(x, weight_ih, weight_hh, bias, weight_peephole, h0, c0, keep, head_weight, head_bias):
    return F.seq_readout_forward(x, weight_ih, weight_hh, bias, weight_peephole, h0, c0, keep, head_weight, head_bias, fake=True)


def _readout_backward(x, weight_ih, weight_hh, weight_peephole, h0, c0, keep, head_weight, hs, cs, gates, tcs, grad_ys, grad_hN,
                      grad_cN, needs, fake: bool):
    if len(needs) != 10:
        raise ValueError(f"curio::seq_readout_backward: needs must hold 10 flags, got {len(needs)}")
    ins = (x, weight_ih, weight_hh, weight_peephole, h0, c0, keep, head_weight, hs, cs, gates, tcs, grad_ys, grad_hN, grad_cN)
    res = F.seq_readout_backward([bool(n) for n in needs], *ins, fake=fake)
    d = [t for i, t in enumerate(res) if i != 7]  # no gradient for keep
    return tuple(_none0(t, x) for t in _own(d, ins))


@torch.library.custom_op("curio::seq_readout_backward", mutates_args=(), device_types="cpu")
def seq_readout_backward_op(
    x: Tensor, weight_ih: Tensor, weight_hh: Tensor, weight_peephole: Tensor | None, h0: Tensor, c0: Tensor, keep: Tensor | None,
    head_weight: Tensor, hs: Tensor, cs: Tensor, gates: Tensor, tcs: Tensor, grad_ys: Tensor | None, grad_hN: Tensor | None,
    grad_cN: Tensor | None, needs: list[bool],
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
    """The backward pass of ``seq_readout_forward``: ``(dx, d_weight_ih, d_weight_hh, d_bias, d_peephole, dh0, dc0, d_head_weight, d_head_bias)``.

    ``needs``: one flag per forward input (keep's is ignored); a gradient not asked for is ``[0]``.
    """
    return _readout_backward(x, weight_ih, weight_hh, weight_peephole, h0, c0, keep, head_weight, hs, cs, gates, tcs, grad_ys, grad_hN,
                             grad_cN, needs, False)


@seq_readout_backward_op.register_fake
def _(x, weight_ih, weight_hh, weight_peephole, h0, c0, keep, head_weight, hs, cs, gates, tcs, grad_ys, grad_hN, grad_cN, needs):
    return _readout_backward(x, weight_ih, weight_hh, weight_peephole, h0, c0, keep, head_weight, hs, cs, gates, tcs, grad_ys, grad_hN,
                             grad_cN, needs, True)


def _readout_grad(ctx: Any, d_ys, d_hN, d_cN, *_):
    saved = ctx.saved_tensors
    need = list(ctx.needs_input_grad)
    need[4] = need[4] and saved[3] is not None
    res = torch.ops.curio.seq_readout_backward(*saved, d_ys, d_hN, d_cN, need)
    d_x, d_w_ih, d_w_hh, d_bias, d_peep, dh0, dc0, d_w_o, d_b_o = res
    flags = [need[i] for i in (0, 1, 2, 3, 4, 5, 6)]
    g = [t if f else None for t, f in zip((d_x, d_w_ih, d_w_hh, d_bias, d_peep, dh0, dc0), flags)]
    return (*g, None, d_w_o if need[8] and d_ys is not None else None, d_b_o if need[9] and d_ys is not None else None)


seq_readout_forward_op.register_autograd(_readout_grad, setup_context=F.SeqReadout.setup_context)


def seq_readout(x, w_ih, w_hh, b, w_p, h0, c0, keep, w_o, b_o) -> tuple[Tensor, ...]:
    """:class:`~curio.world_models._functions.SeqReadout`'s outputs, by the operator where :func:`use_ops`."""
    if not use_ops(x):
        return F.apply(F.SeqReadout, x, w_ih, w_hh, b, w_p, h0, c0, keep, w_o, b_o)
    return torch.ops.curio.seq_readout_forward(x, w_ih, w_hh, b, w_p, h0, c0, keep, w_o, b_o)


# ------------------------------------------------------------------------------------------ free running
@torch.library.custom_op("curio::rollout_forward", mutates_args=(), device_types="cpu")
def rollout_forward_op(xs: Tensor, p0: Tensor, weight_rec: Tensor, weight_peephole: Tensor | None, head_weight: Tensor,
                       head_bias: Tensor, residual: bool) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """The free-running loop on time-major ``xs`` ``[L, M, B, 4H]``: ``(ps, gates, hs, cs, tcs)``."""
    return F.rollout_forward(xs, p0, weight_rec, weight_peephole, head_weight, head_bias, residual)


@rollout_forward_op.register_fake
def _(xs, p0, weight_rec, weight_peephole, head_weight, head_bias, residual):
    return F.rollout_forward(xs, p0, weight_rec, weight_peephole, head_weight, head_bias, residual, fake=True)


def _rollout_backward(gates, hs, cs, tcs, ps, p0, weight_rec, weight_peephole, head_weight, grad_ps, residual, fake: bool):
    ins = (gates, hs, cs, tcs, ps, p0, weight_rec, weight_peephole, head_weight, grad_ps)
    res = F.rollout_backward(residual, gates, hs, cs, tcs, ps, p0, weight_rec, weight_peephole, head_weight, grad_ps, fake=fake)
    return tuple(_none0(t, gates) for t in _own(res, ins))


@torch.library.custom_op("curio::rollout_backward", mutates_args=(), device_types="cpu")
def rollout_backward_op(
    gates: Tensor, hs: Tensor, cs: Tensor, tcs: Tensor, ps: Tensor, p0: Tensor, weight_rec: Tensor, weight_peephole: Tensor | None,
    head_weight: Tensor, grad_ps: Tensor | None, residual: bool,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
    """The free-running loop's backward pass: ``(d_xs, d_p0, d_weight_rec, d_peephole ([0] without), d_head_weight, d_head_bias)``."""
    return _rollout_backward(gates, hs, cs, tcs, ps, p0, weight_rec, weight_peephole, head_weight, grad_ps, residual, False)


@rollout_backward_op.register_fake
def _(gates, hs, cs, tcs, ps, p0, weight_rec, weight_peephole, head_weight, grad_ps, residual):
    return _rollout_backward(gates, hs, cs, tcs, ps, p0, weight_rec, weight_peephole, head_weight, grad_ps, residual, True)


def _rollout_grad(ctx: Any, d_ps, *_):
    saved = ctx.saved_tensors
    d_xs, d_p0, d_rec, d_peep, d_wo, d_bo = torch.ops.curio.rollout_backward(*saved, d_ps, ctx.residual)
    return d_xs, d_p0, d_rec, d_peep if saved[7] is not None else None, d_wo, d_bo, None


rollout_forward_op.register_autograd(_rollout_grad, setup_context=F.SeqRollout.setup_context)


def seq_rollout(xs, p0, w_rec, w_p, w_o, b_o, residual) -> tuple[Tensor, ...]:
    """:class:`~curio.world_models._functions.SeqRollout`'s outputs, by the operator where :func:`use_ops`."""
    if not use_ops(xs):
        return F.apply(F.SeqRollout, xs, p0, w_rec, w_p, w_o, b_o, residual)
    return torch.ops.curio.rollout_forward(xs, p0, w_rec, w_p, w_o, b_o, bool(residual))
