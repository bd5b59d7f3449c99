"""The native kernel as torch operators (curio/world_models/_ops.py): opcheck, torch.compile, meta tensors, bad input."""

from __future__ import annotations

import textwrap

import pytest
import torch

from _snippets import REFUSES, run_python

from curio.world_models import LSTMWorldModel, PeepholeLSTM
from curio.world_models._native import kernel_status

needs_kernel = pytest.mark.skipif(not kernel_status()[0], reason=f"the native kernel is unavailable: {kernel_status()[1]}")
pytestmark = needs_kernel

T, M, B, I, H, P = 5, 2, 16, 19, 10, 6


def _g(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _forward_cases() -> dict[str, tuple]:
    """Sample inputs of every forward operator, each path of the lane kernel (states, readout, fused error, free running)."""
    g = _g(0)

    def r(*s, grad=True, dtype=torch.float32):
        return (0.3 * torch.randn(*s, generator=g, dtype=dtype)).requires_grad_(grad)

    keep = (torch.rand(M, B, T, 1, generator=g) > 0.2).float()
    ops = torch.ops.curio
    return {
        "lane states": (ops.lane_forward.default, (r(M, B, T, I), r(M, 4 * H, I), r(M, 4 * H), r(M, 4 * H, H), r(M, 3, H),
                                                   r(M, B, H), r(M, B, H), None, None, None, None, False, None)),
        "lane readout keep": (ops.lane_forward.default, (r(M, B, T, I), r(M, 4 * H, I), r(M, 4 * H), r(M, 4 * H, H), None,
                                                         r(M, B, H), r(M, B, H), keep, r(M, P, H), r(M, P), None, True, None)),
        "lane sse free running": (ops.lane_forward.default, (r(M, B, T, I - P), r(M, 4 * H, I), r(M, 4 * H), r(M, 4 * H, H), r(M, 3, H),
                                                             r(M, B, H), r(M, B, H), None, r(M, P, H), r(M, P), r(M, B, P), True,
                                                             r(M, B, T, P, grad=False))),
        "scan": (ops.scan_forward.default, (r(M, 3, T, 4 * H), r(M, 4 * H, H), r(M, 3, H), r(M, 3, H), r(M, 3, H), None)),
        "readout single": (ops.seq_readout_forward.default, (r(1, 2, T, I), r(4 * H, I), r(4 * H, H), r(4 * H), r(3, H), r(1, 2, H),
                                                             r(1, 2, H), None, r(P, H), r(P))),
        "readout stack float64": (ops.seq_readout_forward.default, tuple(
            r(*s, dtype=torch.float64) if s else None
            for s in ((M, 2, T, I), (M, 4 * H, I), (M, 4 * H, H), (M, 4 * H), (), (M, 2, H), (M, 2, H), (), (M, P, H), (M, P))
        )),
        "rollout": (ops.rollout_forward.default, (r(T, M, 2, 4 * H), r(M, 2, P), r(M, 4 * H, H + P), r(M, 3, H), r(M, P, H), r(M, P), True)),
    }


@pytest.mark.parametrize("case", list(_forward_cases()))
def test_forward_operators_pass_opcheck(case):
    # opcheck's default checks, all of which apply: test_schema (no input mutated, no output aliasing an
    # input), test_autograd_registration, test_faketensor (the fake kernel's shapes, dtypes and strides
    # against the real one) and test_aot_dispatch_dynamic (traced with dynamic shapes, forward and
    # backward, against eager)
    op, args = _forward_cases()[case]
    torch.library.opcheck(op, args)


def test_backward_operators_pass_opcheck():
    # the four backward operators, on the saved state of a real forward pass; no test is skipped (their
    # autograd registration is checked too: nothing needs their gradient, so none is registered)
    op, args = _forward_cases()["lane readout keep"]
    _, w_ih, _, w_hh, w_p, _, c0, keep, w_o, _, _, residual, _ = args
    with torch.no_grad():
        ys, _, hN, _, work = op(*args)
    g = _g(1)
    lane_args = (work, w_ih.detach(), w_hh.detach(), w_p, w_o.detach(), c0.detach(), keep, None, torch.randn(ys.shape, generator=g),
                 None, torch.randn(hN.shape, generator=g), None, False, residual, False, [True] * 8)
    torch.library.opcheck(torch.ops.curio.lane_backward.default, lane_args)
    sop, sargs = _forward_cases()["scan"]
    with torch.no_grad():
        hs, cs, gates, tcs = sop(*sargs)
    _, s_hh, s_p, h0, c0s, _ = (a.detach() if a is not None else None for a in sargs)
    torch.library.opcheck(torch.ops.curio.scan_backward.default,
                          (gates, hs, cs, tcs, s_hh, s_p, h0, c0s, None, torch.randn(hs.shape, generator=g), None))
    rop, rargs = _forward_cases()["rollout"]
    with torch.no_grad():
        ps, rg, rh, rc, rt = rop(*rargs)
    _, p0, w_rec, rp, rw, _, res = (a.detach() if isinstance(a, torch.Tensor) else a for a in rargs)
    torch.library.opcheck(torch.ops.curio.rollout_backward.default,
                          (rg, rh, rc, rt, ps, p0, w_rec, rp, rw, torch.randn(ps.shape, generator=g), res))
    for case in ("readout single", "readout stack float64"):
        xop, xargs = _forward_cases()[case]
        with torch.no_grad():
            ys, hN, cN, hs, cs, gates, tcs = xop(*xargs)
        x, x_ih, x_hh, _, x_p, xh0, xc0, xkeep, x_o, _ = (a.detach() if a is not None else None for a in xargs)
        torch.library.opcheck(torch.ops.curio.seq_readout_backward.default,
                              (x, x_ih, x_hh, x_p, xh0, xc0, xkeep, x_o, hs, cs, gates, tcs,
                               torch.randn(ys.shape, generator=g, dtype=ys.dtype), torch.randn(hN.shape, generator=g, dtype=hN.dtype),
                               None, [True] * 10))


def _model_loss(model: LSTMWorldModel):
    def loss(x, y):
        p, _ = model.forward_features(x)
        e = model.sequence_sse_features(x, y)
        f = model.free_run_sse_features(x[..., :13], x[..., 0, 13:], y)
        out, cells, (_, c) = model.lstm(x, return_cells=True)
        return (p - y).pow(2).sum() + e.sum() + f.sum() + out.sum() + 0.5 * cells.sum() + c.sum()
    return loss


def _recording(seen: list[str]):
    """A torch.compile backend that notes the graph's operators, then runs it as ``aot_eager`` (AOTAutograd on fake tensors, no codegen)."""
    from torch._dynamo.backends.registry import lookup_backend

    def backend(gm, example_inputs):
        seen.extend(str(n.target) for n in gm.graph.nodes if n.op == "call_function")
        return lookup_backend("aot_eager")(gm, example_inputs)

    return backend


@pytest.mark.parametrize(("backend", "M", "Bx", "dtype"), [
    ("native", None, 16, torch.float32),  # the lane kernel: forward features, fused errors, free running
    ("auto", None, 1, torch.float32),     # the per-sequence node with its readout, the per-sequence rollout
    ("native", 3, 2, torch.float32),      # a stack below the lanes: the per-sequence scan too (return_cells)
    ("native", 3, 16, torch.float64),     # float64: the per-sequence kernels only
])
def test_compiled_fullgraph_forward_and_backward_equal_eager_native_bit_for_bit(backend, M, Bx, dtype):
    # torch.compile(fullgraph=True) traces through the operators (no graph break, their fake kernels
    # under AOTAutograd) and the compiled forward and backward give eager native's numbers bit for bit:
    # the operators run the functions eager runs, and aot_eager runs the ATen ops around them as eager does
    model = LSTMWorldModel(num_models=M, backend=backend, generator=_g(1)).to(dtype)
    lead = () if M is None else (M,)
    g = _g(2)
    x, y = torch.randn(*lead, Bx, 9, 19, generator=g, dtype=dtype), torch.randn(*lead, Bx, 9, 6, generator=g, dtype=dtype)
    loss = _model_loss(model)
    params = list(model.parameters())
    l0 = loss(x, y)
    g0 = torch.autograd.grad(l0, params)
    seen: list[str] = []
    compiled = torch.compile(loss, fullgraph=True, backend=_recording(seen))
    l1 = compiled(x, y)
    g1 = torch.autograd.grad(l1, params)
    assert any(s.startswith("curio.") for s in seen), seen  # the native operators ran, not the torch backend
    assert torch.equal(l0, l1)
    for a, b in zip(g0, g1):
        assert torch.equal(a, b)


def _node_names(t: torch.Tensor) -> set[str]:
    """The names of every node of ``t``'s autograd graph."""
    names, todo = set(), [t.grad_fn]
    while todo:
        fn = todo.pop()
        if fn is not None and fn.name() not in names:
            names.add(fn.name())
            todo.extend(f for f, _ in fn.next_functions)
    return names


def test_eager_calls_keep_the_autograd_functions_and_the_operators_give_their_numbers():
    # eager calls on plain tensors take the autograd Functions (the dispatcher costs a batch of one;
    # scripts/bench_world_model.py); eager_ops() routes them through the operators, bit for bit the same
    from curio.world_models._ops import eager_ops

    for Bx in (1, 16):
        model = LSTMWorldModel(backend="native", generator=_g(3))
        x, y = torch.randn(Bx, 9, 19, generator=_g(4)), torch.randn(Bx, 9, 6, generator=_g(5))
        loss = _model_loss(model)
        names, res = [], []
        for on in (False, True):
            with eager_ops(on):
                names.append(_node_names(model.forward_features(x)[0]))
                lv = loss(x, y)
                res.append((lv, *torch.autograd.grad(lv, list(model.parameters()))))
        assert not any("curio" in n for n in names[0]) and any(n.startswith("GeneratedBackwardFor_curio_") for n in names[1]), names
        assert any(n in ("LaneLayerBackward", "SeqReadoutBackward") for n in names[0]), names[0]
        for a, b in zip(*res):
            assert torch.equal(a, b)


def test_meta_tensors_on_the_native_backend_give_every_shape():
    for Mx in (None, 3):
        lead = () if Mx is None else (Mx,)
        for Bx in (1, 16):
            model = LSTMWorldModel(num_models=Mx, backend="native", device="meta")
            x, y = torch.empty(*lead, Bx, 9, 19, device="meta"), torch.empty(*lead, Bx, 9, 6, device="meta")
            assert model.lstm.resolve(x) == "native"
            p, (h, c) = model.forward_features(x)
            assert p.shape == (*lead, Bx, 9, 6) and h.shape == c.shape == (*lead, Bx, 10) and p.device.type == "meta"
            assert model.sequence_sse_features(x, y).shape == (*lead, Bx)
            f = model.free_run_features(x[..., :13], x[..., 0, 13:])
            assert f.shape == (*lead, Bx, 9, 6)
            out, cells, _ = model.lstm(x, return_cells=True)
            assert out.shape == cells.shape == (*lead, Bx, 9, 10)
            # the backward operators' fake kernels: every gradient has its parameter's shape
            (p.sum() + f.sum() + model.free_run_sse_features(x[..., :13], x[..., 0, 13:], y).sum()).backward()
            for q in model.parameters():
                assert q.grad is not None and q.grad.shape == q.shape and q.grad.device.type == "meta"
    layer = PeepholeLSTM(19, 10, backend="native", device="meta", dtype=torch.float64)
    assert layer(torch.empty(4, 9, 19, device="meta", dtype=torch.float64))[0].shape == (4, 9, 10)


def test_native_still_refuses_torch_func_and_other_tensor_subclasses():
    from curio.world_models._backends import resolve_backend

    layer = PeepholeLSTM(19, 10, backend="native")
    xs = torch.randn(3, 16, 9, 19)
    with pytest.raises(ValueError, match="torch.func"):  # no vmap rule for the operators
        torch.vmap(lambda x: layer(x)[0])(xs)
    with pytest.raises(ValueError, match="subclasses"):
        resolve_backend("native", [torch.empty(2).as_subclass(_Sub)], "f")
    assert resolve_backend("auto", [torch.empty(2).as_subclass(_Sub)], "f") == "torch"


class _Sub(torch.Tensor):
    """A tensor subclass that is not a fake tensor."""


PRELUDE = """
import torch
from curio.world_models import LSTMWorldModel
from curio.world_models import _ops  # registers torch.ops.curio
""" + REFUSES


def _run(code: str, timeout: int = 300) -> str:
    """Runs ``code`` after :data:`PRELUDE` in a fresh interpreter; fails the test on any non-zero exit (a signal included)."""
    return run_python(PRELUDE + textwrap.dedent(code), timeout=timeout)


def test_bad_operator_arguments_raise_value_errors_naming_them_on_every_path():
    # each operator called directly with one argument of the wrong shape, dtype or layout: a ValueError
    # naming it from the real kernel (eager, checked before C), from the fake kernel (meta tensors) and
    # out of a torch.compile trace (the fake kernel's check, before anything runs); never a signal
    out = _run("""
    T, M, B, I, H, P = 5, 2, 16, 19, 10, 6
    ops = torch.ops.curio
    z = lambda *s: torch.zeros(*s)
    lane = [z(M, B, T, I), z(M, 4 * H, I), z(M, 4 * H), z(M, 4 * H, H), z(M, 3, H), z(M, B, H), z(M, B, H), None,
            z(M, P, H), z(M, P), None, False, None]
    scan = [z(M, 3, T, 4 * H), z(M, 4 * H, H), z(M, 3, H), z(M, 3, H), z(M, 3, H), None]
    readout = [z(M, 3, T, I), z(M, 4 * H, I), z(M, 4 * H, H), z(M, 4 * H), None, z(M, 3, H), z(M, 3, H), None, z(M, P, H), z(M, P)]
    roll = [z(T, M, 3, 4 * H), z(M, 3, P), z(M, 4 * H, H + P), None, z(M, P, H), z(M, P), True]
    cases = [
        (ops.lane_forward, lane, 4, "weight_peephole"), (ops.lane_forward, lane, 5, "h0"), (ops.lane_forward, lane, 8, "head weight"),
        (ops.lane_forward, lane, 2, "bias"), (ops.scan_forward, scan, 2, "weight_peephole"), (ops.scan_forward, scan, 4, "c0"),
        (ops.seq_readout_forward, readout, 5, "h0"), (ops.rollout_forward, roll, 5, "head bias"), (ops.rollout_forward, roll, 2, "weight_rec"),
    ]
    for op, good, i, name in cases:
        op(*good)  # the good call runs
        t = good[i]
        for bad in (t[..., :-1].contiguous(), t.double(), t.transpose(-1, -2).contiguous().transpose(-1, -2)):
            if bad.is_contiguous() and bad.shape == t.shape and bad.dtype == t.dtype:
                continue
            args = list(good); args[i] = bad
            refuses(lambda: op(*args), name)                                           # eager: the real kernel
            meta = [a.to("meta") if isinstance(a, torch.Tensor) else a for a in args]
            refuses(lambda: op(*meta), name)                                           # meta: the fake kernel
            f = torch.compile(lambda *a: op(*a)[0].sum(), fullgraph=True, backend="aot_eager")
            e = refuses(lambda: f(*args), name, exc=Exception)                         # the trace
            chain = [e]
            while chain[-1].__cause__ is not None:
                chain.append(chain[-1].__cause__)
            assert any(isinstance(c, ValueError) for c in chain) or "ValueError" in str(e), repr(e)
    # the model's own checks still come first under torch.compile
    m = LSTMWorldModel(backend="native")
    f = torch.compile(lambda x: m.forward_features(x)[0], fullgraph=True, backend="aot_eager")
    refuses(lambda: f(torch.zeros(16, 9, 18)), "x", exc=Exception)
    print("ok")
    """)
    assert out.strip().endswith("ok")


@pytest.mark.slow
@pytest.mark.parametrize(("M", "Bx"), [(None, 16), (None, 1), (3, 2), (3, 16)])
def test_inductor_fullgraph_forward_and_backward_equal_eager_native(M, Bx, tmp_path, monkeypatch):
    # a cache of its own: inductor's on-disk caches key a graph by its ops' names, not by what their
    # fake kernels return, so a graph compiled before an operator's output layout changed fails its
    # stride asserts (docs/world_model.md, "Torch operators")
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path))
    # with inductor the ATen ops around the operators are generated code: its reductions (the loss'
    # sums, the readout's bias gradient in the graph) may add in another order, so the float32 numbers
    # agree to rounding (rtol 1e-5: a few float32 ulps of sums over <= 16 * 9 * 10 terms), not bit for bit;
    # the operators themselves run what eager runs
    model = LSTMWorldModel(num_models=M, backend="native", generator=_g(1))
    lead = () if M is None else (M,)
    g = _g(2)
    x, y = torch.randn(*lead, Bx, 9, 19, generator=g), torch.randn(*lead, Bx, 9, 6, generator=g)
    loss = _model_loss(model)
    params = list(model.parameters())
    l0 = loss(x, y)
    g0 = torch.autograd.grad(l0, params)
    compiled = torch.compile(loss, fullgraph=True)
    l1 = compiled(x, y)
    g1 = torch.autograd.grad(l1, params)
    torch.testing.assert_close(l1, l0, rtol=1e-5, atol=1e-5)
    for a, b in zip(g1, g0):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
