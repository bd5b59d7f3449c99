from __future__ import annotations

import pytest
import torch

from curio.world_models import PeepholeLSTM


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def test_gradcheck_peephole_cell_double():
    cell = PeepholeLSTM(3, 4, init_range=0.5, generator=_gen(), dtype=torch.float64)
    x = torch.randn(2, 5, 3, dtype=torch.float64, generator=_gen(1), requires_grad=True)
    h0 = torch.randn(2, 4, dtype=torch.float64, generator=_gen(2), requires_grad=True)
    c0 = torch.randn(2, 4, dtype=torch.float64, generator=_gen(3), requires_grad=True)
    is_init = torch.zeros(2, 5, dtype=torch.bool)
    is_init[1, 2] = True
    params = list(cell.parameters())

    def f(x, h0, c0, *ps):
        with torch.no_grad():
            for p, v in zip(params, ps):
                p.copy_(v)
        out, (h, c) = torch.func.functional_call(cell, dict(zip([n for n, _ in cell.named_parameters()], ps)), (x, (h0, c0), is_init))
        return out, h, c

    inputs = (x, h0, c0, *[p.detach().clone().requires_grad_(True) for p in params])
    assert torch.autograd.gradcheck(f, inputs, eps=1e-6, atol=1e-5)


def test_gradcheck_stacked_cell_double():
    cell = PeepholeLSTM(3, 2, num_models=2, init_range=0.5, generator=_gen(), dtype=torch.float64)
    names = [n for n, _ in cell.named_parameters()]
    x = torch.randn(2, 2, 4, 3, dtype=torch.float64, generator=_gen(1), requires_grad=True)

    def f(x, *ps):
        return torch.func.functional_call(cell, dict(zip(names, ps)), (x,))[0]

    ps = [p.detach().clone().requires_grad_(True) for p in cell.parameters()]
    assert torch.autograd.gradcheck(f, (x, *ps), eps=1e-6, atol=1e-5)


def test_matches_nn_lstm_with_peepholes_off():
    torch.manual_seed(0)
    lstm = torch.nn.LSTM(19, 10, batch_first=True)
    x = torch.randn(4, 30, 19)
    h0, c0 = torch.randn(1, 4, 10), torch.randn(1, 4, 10)
    ref, (hr, cr) = lstm(x, (h0, c0))
    fast = PeepholeLSTM(19, 10, peephole=False).load_lstm_weights(lstm)
    out, (h, c) = fast(x, (h0[0], c0[0]))
    torch.testing.assert_close(out, ref)
    torch.testing.assert_close(h, hr[0])
    torch.testing.assert_close(c, cr[0])
    # the Python loop (a peephole layer with zero peepholes) gives the same outputs
    loop = PeepholeLSTM(19, 10, peephole=True).load_lstm_weights(lstm)
    out2, _ = loop(x, (h0[0], c0[0]))
    torch.testing.assert_close(out2, ref, atol=1e-6, rtol=1e-5)
    # and the gradients agree
    g_ref = torch.autograd.grad(ref.pow(2).sum(), lstm.weight_hh_l0)[0]
    g = torch.autograd.grad(out2.pow(2).sum(), loop.weight_hh)[0]
    torch.testing.assert_close(g, g_ref, atol=1e-5, rtol=1e-4)


def test_peepholes_change_the_output():
    cell = PeepholeLSTM(5, 3, generator=_gen())
    x = torch.randn(2, 6, 5, generator=_gen(1))
    out, _ = cell(x)
    with torch.no_grad():
        cell.weight_peephole.zero_()
    out0, _ = cell(x)
    assert not torch.allclose(out, out0)


def test_stack_equals_members():
    stack = PeepholeLSTM(4, 3, num_models=3, generator=_gen())
    x = torch.randn(3, 2, 7, 4, generator=_gen(1))
    out, (h, c) = stack(x)
    for k in range(3):
        single = PeepholeLSTM(4, 3)
        single.load_state_dict({n: v[k] for n, v in stack.state_dict().items()})
        o, (hk, ck) = single(x[k])
        torch.testing.assert_close(o, out[k])
        torch.testing.assert_close(hk, h[k])
        torch.testing.assert_close(ck, c[k])


def test_is_init_resets_state():
    cell = PeepholeLSTM(4, 3, generator=_gen())
    a = torch.randn(1, 5, 4, generator=_gen(1))
    b = torch.randn(1, 4, 4, generator=_gen(2))
    joined = torch.cat([a, b], 1)
    is_init = torch.zeros(1, 9, dtype=torch.bool)
    is_init[0, 0] = is_init[0, 5] = True
    out, _ = cell(joined, is_init=is_init)
    torch.testing.assert_close(out[:, :5], cell(a)[0])
    torch.testing.assert_close(out[:, 5:], cell(b)[0])


def test_same_seed_same_weights():
    a = PeepholeLSTM(4, 3, generator=_gen(7))
    b = PeepholeLSTM(4, 3, generator=_gen(7))
    for p, q in zip(a.parameters(), b.parameters()):
        assert torch.equal(p, q)
    assert float(a.weight_ih.detach().abs().max()) <= 0.1


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(input_size=0), "input_size"),
        (dict(input_size=3, hidden_size=-1), "hidden_size"),
        (dict(input_size=3, num_models=0), "num_models"),
        (dict(input_size=3, init_range=float("nan")), "init_range"),
    ],
)
def test_bad_constructor_arguments(kwargs, name):
    with pytest.raises(ValueError, match=f"PeepholeLSTM: {name} must be"):
        PeepholeLSTM(**kwargs)


def test_bad_input_shape():
    cell = PeepholeLSTM(4, 3)
    with pytest.raises(ValueError, match="x must be"):
        cell(torch.zeros(2, 5, 3))
    with pytest.raises(ValueError, match="num_models"):
        cell(torch.zeros(2, 2, 5, 4))
