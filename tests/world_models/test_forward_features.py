"""Every public path of LSTMWorldModel goes through forward_features, so a subclass that overrides it changes them all."""

from __future__ import annotations

import torch

from curio.world_models import LSTMWorldModel, make_synthetic_pushes, sequence_errors


class _Doubled(LSTMWorldModel):
    """An LSTMWorldModel whose predictions (normalised units) are twice the LSTM's."""

    def forward_features(self, x, state=None, is_init=None):
        y, state = super().forward_features(x, state, is_init)
        return 2 * y, state


def _pair():
    data = make_synthetic_pushes(3, T=11)
    base, sub = (cls(generator=torch.Generator().manual_seed(0)) for cls in (LSTMWorldModel, _Doubled))
    base.fit_normalization(data)
    sub.fit_normalization(data)
    return data, base, sub


def test_forward_errors_and_free_runs_of_a_subclass_use_its_forward_features() -> None:
    data, base, sub = _pair()
    x, y = base.training_pairs(data)
    doubled = 2 * base.forward_features(x)[0]
    # the TensorDict forward writes the subclass's prediction, denormalised
    out = sub(data.clone()).get(sub.out_key)[:, :-1]  # the last step predicts past the push
    assert torch.allclose(out, base.features.denormalize("polyflap", doubled), atol=1e-6)
    assert not torch.allclose(out, base(data.clone()).get(base.out_key)[:, :-1], atol=1e-4)
    # the per-sequence errors (the learner's and the trainer's) score the subclass's predictions
    want = 0.5 * (doubled - y).pow(2).sum((-1, -2)) / x.shape[-2]
    assert torch.allclose(sub.sequence_sse_features(x, y), want, atol=1e-6)
    assert torch.allclose(sequence_errors(sub, data), want.detach(), atol=1e-6)
    # the open loop feeds the subclass's own predictions back, step by step
    x_ctrl, p0, _ = base.open_loop_pairs(data)
    pose, state, steps = p0, None, []
    for t in range(x_ctrl.shape[-2]):
        step, state = base.forward_features(torch.cat([x_ctrl[:, t : t + 1], pose.unsqueeze(1)], -1), state,
                                            torch.full((3, 1), t == 0))
        pose = 2 * step[:, 0]
        steps.append(pose)
    assert torch.allclose(sub.free_run_features(x_ctrl, p0), torch.stack(steps, 1), atol=1e-5)


def test_the_lstm_itself_keeps_its_fused_paths_equal_to_the_step_by_step_one() -> None:
    data, base, _ = _pair()
    x_ctrl, p0, _ = base.open_loop_pairs(data)
    assert torch.allclose(base.free_run_features(x_ctrl, p0), base._free_run_by_steps(x_ctrl, p0), atol=1e-5)
