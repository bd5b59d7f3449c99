from __future__ import annotations

import copy

import pytest
import torch
from torchrl.modules import set_recurrent_mode

from curio.world_models import LSTMWorldModel, make_synthetic_pushes, sequence_errors


def _model(**kw) -> LSTMWorldModel:
    return LSTMWorldModel(generator=torch.Generator().manual_seed(0), init_range=0.3, **kw)


def _batch_with_mid_reset():
    """Rows of 14 steps; row 1 holds two pushes (a new one starts at step 6)."""
    a = make_synthetic_pushes(3, T=14, seed=0)
    b = make_synthetic_pushes(3, T=8, seed=1)
    td = a.clone()
    td[1, 6:] = b[1]
    is_init = torch.zeros(3, 14, 1, dtype=torch.bool)
    is_init[:, 0] = True
    is_init[1, 6] = True
    td["is_init"] = is_init
    return td, a, b


@pytest.mark.parametrize("residual", [False, True])
def test_sequence_and_step_by_step_agree_with_mid_batch_reset(residual):
    td, a, b = _batch_with_mid_reset()
    model = _model(residual=residual)
    model.fit_normalization(a)
    whole = model(td.clone())
    preds, hs = [], []
    state = None
    with set_recurrent_mode(False):
        for t in range(td.shape[1]):
            step = td[:, t].clone()
            if state is not None:
                step["recurrent_state_h"], step["recurrent_state_c"] = state
            step = model(step)
            preds.append(step["next", "polyflap_pose_pred"])
            hs.append(step["next", "recurrent_state_h"])
            state = (step["next", "recurrent_state_h"], step["next", "recurrent_state_c"])
    torch.testing.assert_close(torch.stack(preds, 1), whole["next", "polyflap_pose_pred"])
    torch.testing.assert_close(torch.stack(hs, 1), whole["next", "recurrent_state_h"])
    # the second push of row 1 is predicted as if it ran alone
    alone = model(b[1:2, :8].clone())
    torch.testing.assert_close(whole["next", "polyflap_pose_pred"][1, 6:], alone["next", "polyflap_pose_pred"][0])


def test_keys_are_configurable():
    data = make_synthetic_pushes(3, T=6)
    td = data["next"].clone()
    td.rename_key_("polyflap_pose", "obj")
    model = _model(motor_key="motor_command", effector_key="effector_pose", polyflap_key="obj", out_key="obj_pred",
                   recurrent_state_h="h", recurrent_state_c="c")
    model.features.fit(td["motor_command"][:, 0], td["effector_pose"], td["obj"])
    out = model(td)
    assert out["obj_pred"].shape == (3, 6, 6) and out["next", "h"].shape == (3, 6, 10)
    assert model.in_keys[:3] == ["motor_command", "effector_pose", "obj"]


def test_state_dict_holds_normalisation_and_deepcopy_is_independent():
    data = make_synthetic_pushes(6, T=10)
    model = _model()
    model.fit_normalization(data)
    assert "features.polyflap_loc" in model.state_dict()
    twin = copy.deepcopy(model)
    torch.testing.assert_close(sequence_errors(twin, data), sequence_errors(model, data))
    with torch.no_grad():
        twin.head.bias.add_(1.0)
    assert not torch.allclose(sequence_errors(twin, data), sequence_errors(model, data))


def test_stack_and_member_round_trip():
    data = make_synthetic_pushes(5, T=10)
    singles = []
    for seed in (1, 2):
        m = LSTMWorldModel(generator=torch.Generator().manual_seed(seed))
        m.fit_normalization(make_synthetic_pushes(8, T=10, seed=seed))
        singles.append(m)
    stack = LSTMWorldModel.stack(singles)
    errs = sequence_errors(stack, data)
    assert errs.shape == (2, 5)
    for k, m in enumerate(singles):
        torch.testing.assert_close(errs[k], sequence_errors(m, data))
        torch.testing.assert_close(sequence_errors(stack.member(k), data), errs[k])
    out = stack(data.expand(2, *data.shape).clone())
    assert out["next", "polyflap_pose_pred"].shape == (2, 5, 10, 6)


def test_select_gives_the_chosen_members_in_order_with_their_dtype():
    data = make_synthetic_pushes(5, T=10)
    stack = LSTMWorldModel(num_models=4, generator=torch.Generator().manual_seed(0)).double()
    stack.fit_normalization(torch.stack([data] * 4))
    sub = stack.select(torch.tensor([3, 0]))
    assert sub.num_models == 2 and sub.lstm.weight_ih.dtype == torch.float64
    for j, k in enumerate((3, 0)):
        for name, v in sub.state_dict().items():
            assert torch.equal(v[j], stack.state_dict()[name][k]), name
    sub.lstm.weight_ih.data.zero_()  # a copy: the stack keeps its weights
    assert bool(stack.lstm.weight_ih.abs().sum() > 0)
    assert stack.member(2).lstm.weight_ih.dtype == torch.float64
    for bad in ([], [1, 1], [4], [-1]):
        with pytest.raises(ValueError, match="members must be distinct indices"):
            stack.select(bad)
    with pytest.raises(ValueError, match="not a stack"):
        LSTMWorldModel().select([0])


def test_primer_declares_recurrent_state():
    primer = _model().make_tensordict_primer()
    assert set(primer.primers.keys()) == {"recurrent_state_h", "recurrent_state_c"}
    assert primer.primers["recurrent_state_h"].shape[-1] == 10


def test_errors():
    data = make_synthetic_pushes(3, T=6)
    model = _model()
    with pytest.raises(RuntimeError, match="not fitted"):
        model(data.clone())
    model.fit_normalization(data)
    with pytest.raises(ValueError, match="no polyflap pose key"):
        sequence_errors(model, data.exclude(("next", "polyflap_pose")))
    stack = LSTMWorldModel(num_models=2)
    stack.fit_normalization(data.expand(2, *data.shape))
    with pytest.raises(ValueError, match="leading with"):
        stack(data.clone())
    with pytest.raises(ValueError, match="not a stack"):
        model.member(0)
