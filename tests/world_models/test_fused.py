"""The fused LSTM scan, the free-running rollout (kernel and PyTorch fallback) and the open-loop loss."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest
import torch

from _snippets import run_python

from curio.world_models import (
    LSTMWorldModel,
    TrainConfig,
    fit,
    make_synthetic_pushes,
    make_train_config,
    make_world_model,
    open_loop_forecast,
    sequence_errors,
)
from curio.world_models import _scratch, kernel_threads, set_kernel_threads
from curio.world_models._layer import lstm_layer, lstm_rollout
from curio.world_models._native import kernel_status
from curio.world_models._reference import lstm_scan


def kernel_available() -> bool:
    return kernel_status()[0]


def fused_lstm_scan(*args):
    return lstm_layer(*args, backend="native")

D = torch.float64


def _g(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _scan_args(peephole: bool, seed: int = 0):
    M, B, T, I, H = 2, 3, 6, 4, 3
    g = _g(seed)
    args = [
        torch.randn(M, B, T, I, dtype=D, generator=g),
        torch.randn(M, 4 * H, I, dtype=D, generator=g),
        torch.randn(M, 4 * H, H, dtype=D, generator=g),
        torch.randn(M, 4 * H, dtype=D, generator=g),
        torch.randn(M, 3, H, dtype=D, generator=g) if peephole else None,
        torch.randn(M, B, H, dtype=D, generator=g),
        torch.randn(M, B, H, dtype=D, generator=g),
    ]
    keep = (torch.rand(M, B, T, 1, generator=g) > 0.3).to(D)
    return [a.requires_grad_(True) if a is not None else None for a in args], keep


@pytest.fixture(params=["native", "torch"])
def backend(request):
    if request.param == "native" and not kernel_available():
        pytest.skip(f"the native kernel is unavailable: {kernel_status()[1]}")
    return request.param


@pytest.mark.parametrize("peephole", [True, False])
@pytest.mark.parametrize("use_keep", [True, False])
def test_fused_scan_equals_the_autograd_loop(backend, peephole, use_keep):
    args, keep = _scan_args(peephole)
    keep = keep if use_keep else None
    live = [a for a in args if a is not None]
    outs = lstm_layer(*args, keep, backend=backend)
    refs = lstm_scan(*args, keep)
    for o, r in zip(outs, refs):
        torch.testing.assert_close(o, r)
    w = [torch.randn(o.shape, dtype=D, generator=_g(9)) for o in outs]
    g1 = torch.autograd.grad(sum((o * wi).sum() for o, wi in zip(outs, w)), live)
    g2 = torch.autograd.grad(sum((r * wi).sum() for r, wi in zip(refs, w)), live)
    for a, b in zip(g1, g2):
        torch.testing.assert_close(a, b)


def test_fused_scan_gradcheck(backend):
    args, keep = _scan_args(True, seed=1)
    assert torch.autograd.gradcheck(lambda *a: lstm_layer(*a, keep, backend=backend), args, eps=1e-6, atol=1e-5)


def _rollout_args(peephole: bool, seed: int = 0):
    M, B, L, H = 2, 3, 5, 4
    g = _g(seed)
    args = [
        torch.randn(M, B, L, 13, dtype=D, generator=g),
        torch.randn(M, B, 6, dtype=D, generator=g),
        torch.randn(M, 4 * H, 19, dtype=D, generator=g),
        torch.randn(M, 4 * H, H, dtype=D, generator=g),
        torch.randn(M, 4 * H, dtype=D, generator=g),
        torch.randn(M, 3, H, dtype=D, generator=g) if peephole else None,
        0.3 * torch.randn(M, 6, H, dtype=D, generator=g),
        torch.randn(M, 6, dtype=D, generator=g),
    ]
    return [a.requires_grad_(True) if a is not None else None for a in args]


@pytest.mark.parametrize("peephole", [True, False])
@pytest.mark.parametrize("residual", [True, False])
def test_rollout_gradcheck(backend, peephole, residual):
    args = _rollout_args(peephole)
    idx = [i for i, a in enumerate(args) if a is not None]

    def f(*live):
        full = list(args)
        for i, v in zip(idx, live):
            full[i] = v
        return lstm_rollout(*full, residual, backend=backend)

    assert torch.autograd.gradcheck(f, [args[i] for i in idx], eps=1e-6, atol=1e-5)


def test_rollout_backends_agree():
    if not kernel_available():
        pytest.skip("the native kernel is unavailable")
    args = _rollout_args(True, seed=3)
    a = lstm_rollout(*args, True, backend="native")
    torch.testing.assert_close(lstm_rollout(*args, True, backend="torch"), a)


def _stepwise_forecast(model: LSTMWorldModel, data) -> torch.Tensor:
    """The open-loop forecast the slow way: one step of the model at a time, each prediction fed back."""
    feats = model.features
    motor, _, poses = model.trajectory_tensors(data)
    target = data["next", "effector_target"]
    m_n, e_n = feats.normalize("motor", motor), feats.normalize("effector", target)
    p_hat, out, state = poses[..., 0, :], [poses[..., 0, :]], None
    with torch.no_grad():
        for t in range(poses.shape[-2] - 1):
            m_t = m_n if t == 0 else torch.zeros_like(m_n)
            x = torch.cat([m_t, e_n[..., t, :], feats.normalize("polyflap", p_hat)], -1).unsqueeze(-2)
            y, state = model.forward_features(x, state)
            p_hat = feats.denormalize("polyflap", y[..., 0, :])
            out.append(p_hat)
    return torch.stack(out, -2)


@pytest.mark.parametrize("residual", [True, False])
def test_open_loop_forecast_equals_stepping_the_model(residual):
    data = make_synthetic_pushes(5, T=14, seed=2)
    model = LSTMWorldModel(residual=residual, init_range=0.3, generator=_g(0))
    model.fit_normalization(data)
    torch.testing.assert_close(open_loop_forecast(model, data), _stepwise_forecast(model, data), atol=1e-5, rtol=1e-4)


def test_open_loop_loss_trains_the_free_running_model():
    train, test = make_synthetic_pushes(48, T=21, seed=0), make_synthetic_pushes(16, T=21, seed=1)
    poses = test["next", "polyflap_pose"]
    cfg = make_train_config(max_epochs=10, batch_size=8, open_loop_weight=1.0)
    model = make_world_model(cfg, generator=_g(0))
    model.fit_normalization(train)

    def final_mm() -> float:
        return 1000 * float((open_loop_forecast(model, test)[:, -1, :3] - poses[:, -1, :3]).norm(dim=-1).mean())

    before = final_mm()
    fit(model, train, test, cfg, generator=_g(0), progress=False)
    assert bool(torch.isfinite(sequence_errors(model, test)).all())
    # measured: 116 mm -> 45 mm; assert 2x
    assert final_mm() < before / 2


def test_open_loop_weight_is_validated():
    with pytest.raises(ValueError, match="open_loop_weight"):
        TrainConfig(open_loop_weight=-1.0)


def test_lr_decay_is_applied_and_validated(monkeypatch):
    from curio.world_models import _training

    with pytest.raises(ValueError, match="lr_decay"):
        TrainConfig(lr_decay=0.0)
    made, real = [], _training.make_optimizer

    def spy(model, config=None):
        made.append(real(model, config))
        return made[-1]

    monkeypatch.setattr(_training, "make_optimizer", spy)
    train, test = make_synthetic_pushes(8, T=9, seed=0), make_synthetic_pushes(4, T=9, seed=1)
    cfg = make_train_config(max_epochs=3, patience=5, lr=1e-2, lr_decay=0.5)
    res = fit(make_world_model(cfg, generator=_g(0)), train, test, cfg, generator=_g(0), progress=False)
    assert res.epochs_run == 3
    assert made[0].param_groups[0]["lr"] == pytest.approx(1e-2 * 0.5**3)


def test_presets():
    from curio.world_models import PRESETS

    assert PRESETS["paper"].open_loop_weight == 0.0 and PRESETS["paper"].lr_decay == 1.0
    assert PRESETS["paper"].optimizer == "sgd" and PRESETS["paper"].batch_size == 1
    assert PRESETS["default"].open_loop_weight > 0 and PRESETS["default"].lr_decay < 1


# ---- the float32 lane kernel (the whole layer: input projection, recurrence, gradients) ----

needs_kernel = pytest.mark.skipif(not kernel_available(), reason="no C compiler here: the kernel is unavailable")


def _f32_case(M: int, B: int, peephole: bool, expand_x: bool, seed: int = 0):
    T, I, H = 7, 5, 6
    g = _g(seed)
    x = torch.randn(B, T, I, generator=g) if expand_x else torch.randn(M, B, T, I, generator=g)
    ws = [
        0.4 * torch.randn(M, 4 * H, I, generator=g),
        0.4 * torch.randn(M, 4 * H, H, generator=g),
        0.4 * torch.randn(M, 4 * H, generator=g),
        0.4 * torch.randn(M, 3, H, generator=g) if peephole else None,
        torch.randn(M, B, H, generator=g),
        torch.randn(M, B, H, generator=g),
    ]
    keep = (torch.rand(M, B, T, 1, generator=g) > 0.3).float()
    return [x.requires_grad_(True)] + [w.requires_grad_(True) if w is not None else None for w in ws], keep


def _scan_and_grads(fn, args, keep, dtype):
    cast = [a.detach().to(dtype).requires_grad_(True) if a is not None else None for a in args]
    x = cast[0]
    xs = x.unsqueeze(0).expand(cast[1].shape[0], *x.shape) if x.dim() == 3 else x
    outs = fn(xs, *cast[1:], keep.to(dtype))
    w = [torch.randn(o.shape, generator=_g(5)).to(dtype) for o in outs]
    live = [a for a in cast if a is not None]
    grads = torch.autograd.grad(sum((o * wi).sum() for o, wi in zip(outs, w)), live)
    return outs, grads


@needs_kernel
@pytest.mark.parametrize(
    "M, B, peephole, expand_x",
    [(1, 16, True, False), (3, 19, True, False), (2, 5, False, True), (4, 33, True, True), (2, 2, True, False), (1, 1, False, True)],
)
def test_float32_kernels_equal_the_float64_loop(M, B, peephole, expand_x):
    # B = 19, 33: lane groups padded with unused lanes; expand_x: one batch for all models (stride 0);
    # B = 1, 2: too few for a lane group, the per-sequence kernel
    args, keep = _f32_case(M, B, peephole, expand_x)
    outs, grads = _scan_and_grads(fused_lstm_scan, args, keep, torch.float32)
    refs, ref_grads = _scan_and_grads(lstm_scan, args, keep, torch.float64)
    for o, r in zip(outs, refs):
        torch.testing.assert_close(o.double(), r, atol=2e-6, rtol=1e-5)
    for a, b in zip(grads, ref_grads):
        assert a.shape == b.shape
        torch.testing.assert_close(a.double(), b, atol=1e-5, rtol=1e-4)


def _run_here(code: str) -> str:
    """Runs ``code`` in a fresh interpreter, with this module's helpers imported as ``tf``; fails on any non-zero exit."""
    here = Path(__file__).parent
    prelude = f"import sys, torch\nsys.path[:0] = [{str(here)!r}, {str(here.parent)!r}]\nimport test_fused as tf\n"
    return run_python(prelude + textwrap.dedent(code))


@needs_kernel
def test_lane_kernel_threads_split_models_without_changing_a_bit():
    # the C worker pool: 1, 2, 3 parts, then 2 again (a worker that sat out a job joins the next);
    # in a fresh interpreter, as the pool's threads live on in the process that resizes it
    out = _run_here("""
        from curio.world_models import set_kernel_threads
        args, keep = tf._f32_case(5, 9, True, False, seed=3)
        results = []
        for threads in (1, 2, 3, 2):
            set_kernel_threads(threads)
            results.append(tf._scan_and_grads(tf.fused_lstm_scan, args, keep, torch.float32))
        for outs, grads in results[1:]:
            assert all(torch.equal(a, b) for a, b in zip(outs, results[0][0]))
            assert all(torch.equal(a, b) for a, b in zip(grads, results[0][1]))
        print("ok", len(results))
    """)
    assert out.split()[-2:] == ["ok", "4"]


def _avx2_compiles() -> bool:
    import shutil
    import subprocess

    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        return False
    probe = subprocess.run([cc, "-mavx2", "-mfma", "-x", "c", "-E", "-dM", "-"], input="", capture_output=True, text=True, check=False)
    with open("/proc/cpuinfo") as f:
        return probe.returncode == 0 and " avx2 " in f.read()


@needs_kernel
@pytest.mark.parametrize("flags", ["-O3", "-O3 -mavx2 -mfma"])
def test_portable_kernel_build_agrees(tmp_path, flags):
    # the builds without -march=native (8 lanes; scalar lane copies, or AVX2 gathers) give the same
    # numbers up to rounding: the layer, and the fused errors of a stack whose second lane group
    # is partly empty (masked gathers)
    import os
    import subprocess
    import sys

    if "avx2" in flags and not _avx2_compiles():
        pytest.skip("no AVX2 here")
    code = (
        "import torch\n"
        "from curio.world_models import LSTMWorldModel\n"
        "from curio.world_models._native import build_kernel, lane_count\n"
        "from curio.world_models._layer import lstm_layer\n"
        "build_kernel()\n"
        "fused_lstm_scan = lambda *a: lstm_layer(*a, backend='native')\n"
        "g = torch.Generator().manual_seed(0)\n"
        "a = [torch.randn(2, 11, 6, 5, generator=g), 0.4 * torch.randn(2, 24, 5, generator=g),\n"
        "     0.4 * torch.randn(2, 24, 6, generator=g), torch.zeros(2, 24), 0.4 * torch.randn(2, 3, 6, generator=g),\n"
        "     torch.zeros(2, 11, 6), torch.zeros(2, 11, 6)]\n"
        "model = LSTMWorldModel(num_models=2, generator=torch.Generator().manual_seed(1), backend='native')\n"
        "x, y = torch.randn(2, 11, 7, 19, generator=g), torch.randn(2, 11, 7, 6, generator=g)\n"
        "print(lane_count(), float(fused_lstm_scan(*a)[0].sum()), float(model.sequence_sse_features(x, y).sum()))\n"
    )
    env = {**os.environ, "CURIO_KERNEL_CFLAGS": flags, "CURIO_KERNEL_CACHE": str(tmp_path)}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout.split()
    g = torch.Generator().manual_seed(0)
    a = [torch.randn(2, 11, 6, 5, generator=g), 0.4 * torch.randn(2, 24, 5, generator=g),
         0.4 * torch.randn(2, 24, 6, generator=g), torch.zeros(2, 24), 0.4 * torch.randn(2, 3, 6, generator=g),
         torch.zeros(2, 11, 6), torch.zeros(2, 11, 6)]
    ref = float(lstm_scan(*[t.double() for t in a])[0].sum())
    model = LSTMWorldModel(num_models=2, generator=torch.Generator().manual_seed(1)).double()
    x, y = torch.randn(2, 11, 7, 19, generator=g), torch.randn(2, 11, 7, 6, generator=g)
    with torch.no_grad():
        ref_err = float(model.sequence_sse_features(x.double(), y.double()).sum())
    assert int(out[0]) == 8
    assert float(out[1]) == pytest.approx(ref, abs=1e-4)
    assert float(out[2]) == pytest.approx(ref_err, rel=1e-5)


@needs_kernel
@pytest.mark.parametrize("free_running", [False, True])
@pytest.mark.parametrize("residual", [True, False])
@pytest.mark.parametrize("M, B, shared", [(None, 16, False), (3, 21, False), (3, 17, True), (2, 2, False)])
def test_fused_errors_equal_the_predictions_scored_in_pytorch(monkeypatch, free_running, residual, M, B, shared):
    # E_i computed inside the kernel (differences, squares, their gradient) against the model's
    # predictions scored by sse_per_sequence in float64 PyTorch: values, the gradients of every
    # parameter and of the inputs; B = 21, 17: a padded lane group, shared: one batch for the
    # whole stack, B = 2: too few for a lane group (the unfused path)
    from curio.world_models import sse_per_sequence

    g = _g(8)
    model = LSTMWorldModel(num_models=M, residual=residual, init_range=0.3, generator=g)
    lead = () if M is None or shared else (M,)
    L = 9
    x = torch.randn(*lead, B, L, 19, generator=g)
    y = torch.randn(*lead, B, L, 6, generator=g)
    w = torch.randn(*((M,) if M else ()), B, generator=g)

    def run(m, dtype):
        xs = x.to(dtype).requires_grad_(True)
        ys = y.to(dtype)
        xe, ye = (xs.expand(M, *xs.shape), ys.expand(M, *ys.shape)) if shared else (xs, ys)
        if free_running:
            xc, p0 = xs[..., :13], xs[..., 0, 13:]
            fused = m.free_run_sse_features(xc, p0, ys)
            ref = lambda: sse_per_sequence(m.free_run_features(xe[..., :13], xe[..., 0, 13:]), ye)
        else:
            fused = m.sequence_sse_features(xs, ys)
            ref = lambda: sse_per_sequence(m.forward_features(xs)[0], ye)
        return fused, torch.autograd.grad((fused * w.to(dtype)).sum(), [xs, *m.parameters()]), ref

    model.backend = "native"
    e32, g32, _ = run(model, torch.float32)
    ref_model = model.clone().double()
    ref_model.backend = "torch"
    e64, g64, ref = run(ref_model, torch.float64)
    assert e32.shape == ((M,) if M else ()) + (B,)
    torch.testing.assert_close(e64, ref(), atol=1e-12, rtol=1e-12)  # the unfused path is sse_per_sequence itself
    torch.testing.assert_close(e32.double(), e64, atol=1e-5, rtol=1e-5)
    for a, b in zip(g32, g64):
        torch.testing.assert_close(a.double(), b, atol=1e-4, rtol=1e-4)


def test_fused_errors_check_their_arguments():
    model = LSTMWorldModel(num_models=2)
    with pytest.raises(ValueError, match="prediction and target"):
        model.sequence_sse_features(torch.randn(2, 16, 9, 19), torch.randn(2, 16, 8, 6))
    with pytest.raises(ValueError, match="PeepholeLSTM"):
        model.sequence_sse_features(torch.randn(2, 16, 9, 18), torch.randn(2, 16, 9, 6))


@needs_kernel
@pytest.mark.parametrize("M", [None, 3])
@pytest.mark.parametrize("B", [1, 4, 21])
def test_fused_readout_equals_the_layer_then_a_linear_map(monkeypatch, M, B):
    # the kernel's fused readout (head) against the layer's outputs mapped in PyTorch, values and
    # gradients of everything (x, weights, the readout, the initial and the last state)
    from curio.world_models import PeepholeLSTM

    g = _g(4)
    lead = () if M is None else (M,)
    layer = PeepholeLSTM(5, 6, num_models=M, init_range=0.4, generator=g)
    x = torch.randn(*lead, B, 8, 5, generator=g, requires_grad=True)
    w = (0.4 * torch.randn(*lead, 3, 6, generator=g)).requires_grad_(True)
    b = (0.4 * torch.randn(*lead, 3, generator=g)).requires_grad_(True)
    h0 = torch.randn(*lead, B, 6, generator=g, requires_grad=True)
    c0 = torch.randn(*lead, B, 6, generator=g, requires_grad=True)
    is_init = torch.rand(*lead, B, 8, generator=g) < 0.2

    def run():
        y, (hn, cn) = layer(x, (h0, c0), is_init, readout=(w, b))
        loss = (y * torch.linspace(-1, 1, y.numel()).view(y.shape)).sum() + (hn * 0.3).sum() + cn.sum()
        return (y, hn, cn), torch.autograd.grad(loss, [x, w, b, h0, c0, *layer.parameters()])

    layer.backend = "native"
    fused = run()
    layer.backend = "torch"
    ref = run()
    assert fused[0][0].shape == (*lead, B, 8, 3)
    for a, r in zip(fused[0] + fused[1], ref[0] + ref[1]):
        torch.testing.assert_close(a, r, atol=2e-5, rtol=1e-4)


@needs_kernel
@pytest.mark.parametrize("M", [None, 3])
@pytest.mark.parametrize("B", [1, 3])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("with_keep", [False, True])
def test_per_sequence_readout_node_equals_the_composite(M, B, dtype, with_keep):
    # batches too small for the lanes run SeqReadout (projection, scan and readout in one C call
    # each way); its values and every gradient must be those of the composite it replaces
    # (lstm_layer: baddbmm, the C scan, the 4-D matmul of the readout) up to rounding: its sums
    # over the 5 inputs, 6 cells and 7 steps run in another order
    from curio.world_models import PeepholeLSTM, _layer

    g = _g(11)
    lead = () if M is None else (M,)
    layer = PeepholeLSTM(5, 6, num_models=M, init_range=0.4, generator=g, dtype=dtype, backend="native")
    x = torch.randn(*lead, B, 7, 5, generator=g, dtype=dtype, requires_grad=True)
    w = (0.4 * torch.randn(*lead, 3, 6, generator=g, dtype=dtype)).requires_grad_(True)
    b = (0.4 * torch.randn(*lead, 3, generator=g, dtype=dtype)).requires_grad_(True)
    h0 = torch.randn(*lead, B, 6, generator=g, dtype=dtype, requires_grad=True)
    c0 = torch.randn(*lead, B, 6, generator=g, dtype=dtype, requires_grad=True)
    is_init = (torch.rand(*lead, B, 7, generator=g) < 0.3) if with_keep else None
    calls = []

    def run():
        y, (hn, cn) = layer(x, (h0, c0), is_init, readout=(w, b))
        loss = (y * torch.linspace(-1, 1, y.numel(), dtype=dtype).view(y.shape)).sum() + (hn * 0.3).sum() + cn.sin().sum()
        return (y, hn, cn, *torch.autograd.grad(loss, [x, w, b, h0, c0, *layer.parameters()]))

    real = _layer.seq_readout

    def composite(*args):  # what ran before: lstm_layer on the parameters with a leading [M]
        calls.append(1)
        xx, w_ih, w_hh, bias, w_p, h, c, keep, w_o, b_o = args
        if w_ih.dim() == 2:  # a single model's outputs come without the [M]
            w_ih, w_hh, bias, w_p, w_o, b_o = (t.unsqueeze(0) for t in (w_ih, w_hh, bias, w_p, w_o, b_o))
            return [t[0] for t in _layer.lstm_layer(xx, w_ih, w_hh, bias, w_p, h, c, keep, (w_o, b_o), backend="native")]
        return _layer.lstm_layer(xx, w_ih, w_hh, bias, w_p, h, c, keep, (w_o, b_o), backend="native")

    fused = run()
    _layer.seq_readout = composite
    try:
        ref = run()
    finally:
        _layer.seq_readout = real
    assert calls, "the per-sequence readout path did not run"
    tol = {"rtol": 1e-5, "atol": 1e-6} if dtype == torch.float32 else {"rtol": 1e-12, "atol": 1e-13}
    for a, r in zip(fused, ref):
        assert a.shape == r.shape and a.dtype == r.dtype
        torch.testing.assert_close(a, r, **tol)
    if dtype == torch.float64:  # and the node's own backward is the derivative of its forward
        def f(x_, w_, b_, h_, c_):
            y, (hn, cn) = layer(x_, (h_, c_), is_init, readout=(w_, b_))
            return y, hn, cn
        assert torch.autograd.gradcheck(f, (x, w, b, h0, c0))


def test_readout_arguments_are_checked():
    from curio.world_models import PeepholeLSTM

    layer = PeepholeLSTM(5, 6)
    x = torch.randn(2, 4, 5)
    with pytest.raises(ValueError, match="readout"):
        layer(x, readout=(torch.zeros(3, 7), torch.zeros(3)))
    with pytest.raises(ValueError, match="return_cells and readout"):
        layer(x, return_cells=True, readout=(torch.zeros(3, 6), torch.zeros(3)))


@needs_kernel
@pytest.mark.parametrize("residual", [True, False])
@pytest.mark.parametrize("M, B", [(1, 16), (3, 21), (2, 1)])
def test_free_running_float32_kernels_equal_the_float64_loop(monkeypatch, residual, M, B):
    # the float32 rollout (the lane kernel with the readout fed back) against PyTorch in float64
    g = _g(6)
    H, L = 6, 9
    args = [
        torch.randn(M, B, L, 13, generator=g),
        torch.randn(M, B, 6, generator=g),
        0.3 * torch.randn(M, 4 * H, 19, generator=g),
        0.3 * torch.randn(M, 4 * H, H, generator=g),
        0.3 * torch.randn(M, 4 * H, generator=g),
        0.3 * torch.randn(M, 3, H, generator=g),
        0.3 * torch.randn(M, 6, H, generator=g),
        0.3 * torch.randn(M, 6, generator=g),
    ]
    w = torch.randn(M, B, L, 6, generator=_g(7))

    def run(dtype):
        live = [a.to(dtype).requires_grad_(True) for a in args]
        y = lstm_rollout(*live, residual, backend="native" if dtype == torch.float32 else "torch")
        return y, torch.autograd.grad((y * w.to(dtype)).sum(), live)

    y32, g32 = run(torch.float32)
    y64, g64 = run(torch.float64)
    torch.testing.assert_close(y32.double(), y64, atol=1e-5, rtol=1e-5)
    for a, b in zip(g32, g64):
        torch.testing.assert_close(a.double(), b, atol=1e-4, rtol=1e-4)


def test_kernel_threads_setting_is_validated_and_the_cores_by_default():
    import os

    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="set_kernel_threads"):
            set_kernel_threads(bad)
    try:
        set_kernel_threads(3)
        assert kernel_threads() == 3
    finally:
        set_kernel_threads(None)
    assert kernel_threads() == max(1, min(8, len(os.sched_getaffinity(0))))


@needs_kernel
def test_kernel_threads_work_in_a_forked_child():
    # the thread pool of the parent does not survive a fork; the child must not hang on it
    # (forked from a fresh interpreter whose kernel threads exist, not from pytest's process)
    out = _run_here("""
        import multiprocessing as mp
        from curio.world_models import set_kernel_threads
        args, keep = tf._f32_case(4, 16, True, False, seed=8)
        set_kernel_threads(2)
        expected = tf.fused_lstm_scan(*[a.detach() if a is not None else None for a in args], keep)[0]
        ctx = mp.get_context("fork")
        with ctx.Pool(1) as pool:
            got = pool.apply_async(tf._scan_in_child, (args, keep)).get(timeout=60)
        assert torch.equal(got, expected)
        print("ok")
    """)
    assert out.split()[-1] == "ok"


def _scan_in_child(args, keep):
    return fused_lstm_scan(*[a.detach() if a is not None else None for a in args], keep)[0]


@needs_kernel
def test_scratch_buffers_are_reused_only_once_free():
    # the lane kernel's state for the backward pass comes from a pool: a step after a finished
    # one gets the same buffer; a graph still alive keeps its own, so two graphs alive at once
    # and a retained graph differentiated twice give the gradients of separate runs
    pool = _scratch.SCRATCH
    pool.clear()
    model = LSTMWorldModel(num_models=3, init_range=0.3, generator=_g(9))
    g = _g(10)
    xs = [torch.randn(3, 16, 9, 19, generator=g) for _ in range(2)]
    ys = [torch.randn(3, 16, 9, 6, generator=g) for _ in range(2)]
    params = list(model.parameters())

    def grads(i, **kw):
        return torch.autograd.grad(model.sequence_sse_features(xs[i], ys[i]).sum(), params, **kw)

    ref = [grads(0), grads(1)]
    n_after_two_steps = len(pool._buffers)  # one work buffer and one room buffer, reused
    assert n_after_two_steps == 2
    e0 = model.sequence_sse_features(xs[0], ys[0]).sum()  # alive ...
    e1 = model.sequence_sse_features(xs[1], ys[1]).sum()  # ... so this one needs a buffer of its own
    assert len(pool._buffers) == 3
    for got, want in zip((torch.autograd.grad(e1, params), torch.autograd.grad(e0, params, retain_graph=True)), (ref[1], ref[0])):
        assert all(torch.equal(a, b) for a, b in zip(got, want))
    grads(1)  # another step in between reuses a free buffer, not e0's
    again = torch.autograd.grad(e0, params)
    assert all(torch.equal(a, b) for a, b in zip(again, ref[0]))


def test_scratch_pool_keeps_to_its_size():
    pool = _scratch._ScratchPool(max_bytes=3 * 4 * (1000 + 16))
    like = torch.empty(1)
    held = [pool.empty(like, (1000,)) for _ in range(3)]  # in use: three buffers
    assert len(pool._buffers) == 3
    a = pool.empty(like, (1000,))  # a fourth: over the size, the oldest (in use) leaves the pool
    assert len(pool._buffers) == 3 and a.data_ptr() % 64 == 0
    del held
    b = pool.empty(like, (1000,))  # free ones are handed out again
    assert any(b.data_ptr() - buf.data_ptr() in range(64) for buf in pool._buffers)
    assert len(pool._buffers) == 3
