"""The contract every LSTM backend keeps, the backend choice, and the torch backend under torch.func."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.modules import set_recurrent_mode

from curio.world_models import LSTMWorldModel, PeepholeLSTM, available_backends, make_synthetic_pushes
from curio.world_models._native import kernel_status
from curio.world_models._reference import lstm_scan, lstm_scan_bptt

NATIVE = kernel_status()[0]
BACKENDS = ["torch", "native"]


@pytest.fixture(params=BACKENDS)
def backend(request) -> str:
    if request.param == "native" and not NATIVE:
        pytest.skip(f"the native kernel is unavailable: {kernel_status()[1]}")
    return request.param


def _g(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


# ------------------------------------------------------------------ the contract
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("M, B", [(None, 1), (None, 16), (3, 2), (3, 21)])
@pytest.mark.parametrize("peephole", [True, False])
def test_values_and_every_gradient_match_a_float64_reference(backend, dtype, M, B, peephole):
    # outputs, cell states, last state and the gradients of x, h0, c0 and every parameter, with
    # resets inside the sequences, against lstm_scan (autograd's loop) in float64
    T, I, H = 7, 5, 6
    g = _g(1)
    lead = () if M is None else (M,)
    layer = PeepholeLSTM(I, H, num_models=M, peephole=peephole, init_range=0.4, generator=g, backend=backend, dtype=dtype)
    x = torch.randn(*lead, B, T, I, generator=g, dtype=dtype, requires_grad=True)
    h0 = torch.randn(*lead, B, H, generator=g, dtype=dtype, requires_grad=True)
    c0 = torch.randn(*lead, B, H, generator=g, dtype=dtype, requires_grad=True)
    is_init = torch.rand(*lead, B, T, generator=g) < 0.25
    out, cells, (hn, cn) = layer(x, (h0, c0), is_init, return_cells=True)
    w = [torch.randn(t.shape, generator=_g(2), dtype=dtype) for t in (out, cells, hn, cn)]
    loss = sum((t * wi).sum() for t, wi in zip((out, cells, hn, cn), w))
    grads = torch.autograd.grad(loss, [x, h0, c0, *layer.parameters()])

    un = (lambda t: t.unsqueeze(0)) if M is None else (lambda t: t)
    ref_in = [t.detach().double().requires_grad_(True) for t in (x, h0, c0, *layer.parameters())]
    rx, rh, rc, *rp = ref_in
    w_ih, w_hh, b = (un(p) for p in rp[:3])
    w_p = un(rp[3]) if peephole else None
    keep = (~un(is_init)).unsqueeze(-1).double()
    r_out, r_cells, r_h, r_c = lstm_scan(un(rx), w_ih, w_hh, b, w_p, un(rh), un(rc), keep)
    sq = (lambda t: t[0]) if M is None else (lambda t: t)
    refs = [sq(r_out), sq(r_cells), sq(r_h), sq(r_c)]
    ref_loss = sum((t * wi.double()).sum() for t, wi in zip(refs, w))
    ref_grads = torch.autograd.grad(ref_loss, ref_in)
    tol = {"atol": 1e-5, "rtol": 1e-4} if dtype == torch.float32 else {"atol": 1e-10, "rtol": 1e-9}
    for got, want in zip((out, cells, hn, cn), refs):
        torch.testing.assert_close(got.double(), want, **tol)
    for got, want in zip(grads, ref_grads):
        torch.testing.assert_close(got.double(), want, **tol)


@pytest.mark.parametrize("peephole", [True, False])
@pytest.mark.parametrize("residual", [True, False])
def test_step_mode_equals_sequence_mode_and_is_init_resets(backend, peephole, residual):
    # row 1 holds two pushes (a new one starts at step 6): stepping the model one step at a time
    # (state carried under "next") gives the whole-sequence predictions, and the second push is
    # predicted as if it ran alone
    a = make_synthetic_pushes(3, T=14, seed=0)
    b = make_synthetic_pushes(3, T=8, seed=1)
    td = a.clone()
    td[1, 6:] = b[1]
    is_init = torch.zeros(3, 14, 1, dtype=torch.bool)
    is_init[:, 0] = True
    is_init[1, 6] = True
    td["is_init"] = is_init
    model = LSTMWorldModel(peephole=peephole, residual=residual, backend=backend, init_range=0.3, generator=_g(0))
    model.fit_normalization(a)
    whole = model(td.clone())
    preds, state = [], None
    with set_recurrent_mode(False):
        for t in range(14):
            step = td[:, t].clone()
            if state is not None:
                step["recurrent_state_h"], step["recurrent_state_c"] = state
            step = model(step)
            preds.append(step["next", "polyflap_pose_pred"])
            state = (step["next", "recurrent_state_h"], step["next", "recurrent_state_c"])
    torch.testing.assert_close(torch.stack(preds, 1), whole["next", "polyflap_pose_pred"], atol=1e-5, rtol=1e-4)
    alone = model(b[1:2, :8].clone())
    torch.testing.assert_close(whole["next", "polyflap_pose_pred"][1, 6:], alone["next", "polyflap_pose_pred"][0], atol=1e-5, rtol=1e-4)


def test_the_backends_agree_on_the_model_losses():
    if not NATIVE:
        pytest.skip("the native kernel is unavailable")
    g = _g(3)
    model = LSTMWorldModel(num_models=2, init_range=0.3, generator=g, backend="native")
    x, y = torch.randn(2, 16, 9, 19, generator=g), torch.randn(2, 16, 9, 6, generator=g)
    res = {}
    for be in BACKENDS:
        model.backend = be
        e = model.sequence_sse_features(x, y) + model.free_run_sse_features(x[..., :13], x[..., 0, 13:], y)
        res[be] = (e, *torch.autograd.grad(e.sum(), list(model.parameters())))
    for a, b in zip(res["native"], res["torch"]):
        torch.testing.assert_close(a, b, atol=2e-5, rtol=1e-4)


# ------------------------------------------------------------------ choosing a backend
def test_available_backends_and_auto():
    avail = available_backends()
    assert avail["torch"] == "available"
    assert avail["native"] == ("available" if NATIVE else f"unavailable: {kernel_status()[1]}")
    layer = PeepholeLSTM(3, 4)
    x = torch.randn(2, 5, 3)
    assert layer.resolve(x) == ("native" if NATIVE else "torch")
    assert layer.double().resolve(x.double()) == "torch"  # auto: native only for float32
    assert PeepholeLSTM(3, 4, backend="torch").resolve(x) == "torch"


@pytest.mark.parametrize("bad", ["cuda", "fast", None, 1])
def test_unknown_backend_names_are_refused(bad):
    with pytest.raises(ValueError, match="backend must be one of"):
        PeepholeLSTM(3, 4, backend=bad)
    with pytest.raises(ValueError, match="backend"):
        LSTMWorldModel(backend=bad)


def test_peephole_false_runs_torch_lstm_on_every_entry_point(monkeypatch):
    # without peepholes, a single model's forward, forward_features and sequence errors call
    # torch.lstm, and its free run torch.lstm_cell, on every backend
    from curio.world_models import _reference

    calls = {"lstm": 0, "cell": 0}
    real_lstm, real_cell = torch.lstm, torch.lstm_cell

    def spy_lstm(*a, **k):
        calls["lstm"] += 1
        return real_lstm(*a, **k)

    def spy_cell(*a, **k):
        calls["cell"] += 1
        return real_cell(*a, **k)

    monkeypatch.setattr(_reference.torch, "lstm", spy_lstm)
    monkeypatch.setattr(_reference.torch, "lstm_cell", spy_cell)
    data = make_synthetic_pushes(4, T=9)
    for be in ["auto", "torch"] + (["native"] if NATIVE else []):
        model = LSTMWorldModel(peephole=False, backend=be)
        model.fit_normalization(data)
        x, y = model.training_pairs(data)
        before = calls["lstm"]
        model(data.clone())
        model.forward_features(x)
        model.sequence_sse_features(x, y)
        assert calls["lstm"] == before + 3, be
        before = calls["cell"]
        model.free_run_features(x[..., :13], x[..., 0, 13:])
        assert calls["cell"] == before + x.shape[1], be


def _scan_args(peephole: bool, seed: int = 11, M: int = 2, B: int = 3, T: int = 6, I: int = 4, H: int = 5):
    g = _g(seed)
    d = torch.float64
    args = [torch.randn(M, B, T, I, generator=g, dtype=d), 0.5 * torch.randn(M, 4 * H, I, generator=g, dtype=d),
            0.5 * torch.randn(M, 4 * H, H, generator=g, dtype=d), torch.randn(M, 4 * H, generator=g, dtype=d),
            torch.randn(M, 3, H, generator=g, dtype=d) if peephole else None,
            torch.randn(M, B, H, generator=g, dtype=d), torch.randn(M, B, H, generator=g, dtype=d)]
    return [a.requires_grad_(True) if a is not None else None for a in args]


@pytest.mark.parametrize("peephole", [True, False])
@pytest.mark.parametrize("with_keep", [True, False])
@pytest.mark.parametrize("outputs", ["hs", "cs", "last"])
def test_hand_written_bptt_equals_autograds_loop(peephole, with_keep, outputs):
    # values and the gradients of every input, whichever outputs the loss uses (resets inside too)
    args = _scan_args(peephole)
    M, B, T = args[0].shape[:3]
    keep = (torch.rand(M, B, T, 1, generator=_g(12)) > 0.3).double() if with_keep else None
    live = [a for a in args if a is not None]

    def run(fn):
        hs, cs, hn, cn = fn(*args, keep)
        loss = {"hs": hs.sin().sum(), "cs": cs.cos().sum(), "last": (hn * hn).sum() + cn.exp().sum()}[outputs]
        return [hs, cs, hn, cn, *torch.autograd.grad(loss, live)]

    for got, want in zip(run(lstm_scan_bptt), run(lstm_scan)):
        torch.testing.assert_close(got, want, atol=1e-12, rtol=1e-10)


def test_hand_written_bptt_refuses_a_gradient_of_its_gradient_and_torch_func_gets_autograds_loop():
    args = _scan_args(True)
    loss = lstm_scan_bptt(*args)[0].pow(2).sum()
    with pytest.raises(RuntimeError, match="not itself differentiable"):
        torch.autograd.grad(loss, args[1], create_graph=True)
    # under torch.func every composition holds: the Hessian of a weight equals autograd's loop's
    rest = [a.detach() if a is not None else None for a in args]

    def f(fn):
        return lambda w: fn(rest[0], rest[1], w, *rest[3:])[0].pow(2).sum()

    hess = torch.func.jacrev(torch.func.grad(f(lstm_scan_bptt)))(rest[2])
    want = torch.func.jacrev(torch.func.grad(f(lstm_scan)))(rest[2])
    assert want.abs().max() > 0.1
    torch.testing.assert_close(hess, want, atol=1e-12, rtol=1e-10)


# ------------------------------------------------------------------ torch.func and tensordict
def test_torch_backend_under_vmap_from_modules_equals_a_loop():
    # tensordict's ensemble recipe: stack single models' parameters with from_modules and vmap a
    # functional call over them; the result equals a loop over the members and the stacked model
    members = [LSTMWorldModel(backend="torch", init_range=0.3, generator=_g(k)) for k in range(3)]
    data = make_synthetic_pushes(5, T=9)
    for m in members:
        m.fit_normalization(data)
    x, _ = members[0].training_pairs(data)
    params = TensorDict.from_modules(*members)
    base = members[0]

    def one(p, x):
        with p.to_module(base):
            return base.forward_features(x)[0]

    stacked = torch.vmap(one, (0, None))(params, x)
    loop = torch.stack([m.forward_features(x)[0] for m in members])
    torch.testing.assert_close(stacked, loop)
    stack = LSTMWorldModel.stack(members)
    torch.testing.assert_close(stack.forward_features(x)[0], loop, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("peephole", [True, False])
def test_torch_backend_under_grad_and_functional_call(peephole):
    model = LSTMWorldModel(backend="torch", peephole=peephole, init_range=0.3, generator=_g(4))
    g = _g(5)
    x, y = torch.randn(3, 8, 19, generator=g), torch.randn(3, 8, 6, generator=g)
    params = {k: v.detach() for k, v in model.named_parameters()}
    lstm_params = {k: v.detach() for k, v in model.lstm.named_parameters()}

    def loss(p):
        return torch.func.functional_call(model.lstm, p, (x,))[0].sum()

    grads = torch.func.grad(loss)(lstm_params)
    ref = torch.autograd.grad(model.lstm(x)[0].sum(), list(model.lstm.parameters()))
    for got, want in zip(grads.values(), ref):
        torch.testing.assert_close(got, want, atol=1e-6, rtol=1e-5)

    def sse(p):
        with TensorDict(p, []).unflatten_keys(".").to_module(model):
            return model.sequence_sse_features(x, y).sum()

    g_sse = torch.func.grad(sse)(params)
    ref_sse = torch.autograd.grad(model.sequence_sse_features(x, y).sum(), list(model.parameters()))
    for got, want in zip(g_sse.values(), ref_sse):
        torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-4)


def test_auto_falls_back_to_torch_under_vmap_and_native_refuses_it():
    layer = PeepholeLSTM(3, 4, init_range=0.3, generator=_g(6))
    xs = torch.randn(2, 4, 5, 3, generator=_g(7))
    out = torch.vmap(lambda x: layer(x)[0])(xs)
    torch.testing.assert_close(out, torch.stack([layer(x)[0] for x in xs]), atol=1e-6, rtol=1e-5)
    if NATIVE:
        layer.backend = "native"
        with pytest.raises(ValueError, match="torch.func"):
            torch.vmap(lambda x: layer(x)[0])(xs)


def test_meta_device_shapes_on_the_torch_backend():
    # the torch backend sees through to shapes on the meta device (no data, no kernel)
    model = LSTMWorldModel(num_models=2, backend="torch", device="meta")
    x = torch.empty(2, 4, 9, 19, device="meta")
    y = torch.empty(2, 4, 9, 6, device="meta")
    assert model.forward_features(x)[0].shape == (2, 4, 9, 6)
    assert model.sequence_sse_features(x, y).shape == (2, 4)
    assert model.free_run_features(x[..., :13], x[..., 0, 13:]).shape == (2, 4, 9, 6)
    is_init = torch.zeros(2, 4, 9, dtype=torch.bool, device="meta")
    out, cells, _ = model.lstm(x, None, is_init, return_cells=True)
    assert out.device.type == "meta" and cells.shape == (2, 4, 9, 10)
    # "auto" on meta tensors is torch; "native" there runs the operators' fake kernels (tests/world_models/test_ops.py)
    assert LSTMWorldModel(backend="auto", device="meta").lstm.resolve(x) == "torch"


def test_checkpoints_keep_the_backend_and_old_ones_load_as_auto(tmp_path):
    from curio.world_models import load_checkpoint, save_checkpoint

    model = LSTMWorldModel(backend="torch", generator=_g(8))
    model.fit_normalization(make_synthetic_pushes(4, T=6))
    loaded = load_checkpoint(save_checkpoint(model, tmp_path / "wm.pt"))
    assert loaded.backend == "torch" and loaded.config() == model.config()
    cfg = model.config()
    del cfg["backend"]  # a checkpoint written before backends existed
    assert LSTMWorldModel.from_config(cfg).backend == "auto"
