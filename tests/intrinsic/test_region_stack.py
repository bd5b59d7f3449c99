"""The region ensemble evaluates its models as one stack, with the results of a loop over them."""

from __future__ import annotations

import pytest
import torch

from curio.intrinsic._curiosity import RegionEnsemble
from curio.world_models import LSTMWorldModel, make_synthetic_pushes, open_loop_forecast
from curio.world_models import sequence_errors as single_errors


@pytest.mark.parametrize("backend", ["torch", "auto"])
def test_stacked_region_ensemble_equals_a_loop_over_regions(backend):
    data = make_synthetic_pushes(23, T=11, seed=3)
    models = {}
    for r in range(3):
        m = LSTMWorldModel(generator=torch.Generator().manual_seed(r), init_range=0.3, backend=backend)
        m.fit_normalization(data[r::3])
        models[r] = m

    def route(motor):
        return (motor[:, 0] > motor[:, 0].median()).long() + (motor[:, 1] > motor[:, 1].median()).long()

    ens = RegionEnsemble(models, route)
    regions = ens.regions_of(data)
    assert len(regions.unique()) == 3
    errs, fc, pred = ens.sequence_errors(data), ens.open_loop_forecast(data), ens.predict(data)
    for r, m in models.items():
        idx = (regions == r).nonzero().reshape(-1)
        torch.testing.assert_close(errs[idx], single_errors(m, data[idx]), atol=1e-5, rtol=1e-4)
        torch.testing.assert_close(fc[idx], open_loop_forecast(m, data[idx]), atol=1e-5, rtol=1e-4)
        with torch.no_grad():
            want = m(data[idx].clone()).get(m.out_key)
        torch.testing.assert_close(pred[idx], want, atol=1e-5, rtol=1e-4)


class _Doubled(LSTMWorldModel):
    """Predictions (normalised units) twice the LSTM's."""

    def forward_features(self, x, state=None, is_init=None):
        y, state = super().forward_features(x, state, is_init)
        return 2 * y, state


def test_an_ensemble_of_a_subclass_runs_the_subclass_s_own_forward():
    data = make_synthetic_pushes(12, T=11, seed=4)
    models = {}
    for r in range(2):
        m = _Doubled(generator=torch.Generator().manual_seed(r), init_range=0.3)
        m.fit_normalization(data)
        models[r] = m
    ens = RegionEnsemble(models, lambda motor: (motor[:, 1] > motor[:, 1].median()).long())
    regions = ens.regions_of(data)
    assert regions.unique().tolist() == [0, 1]
    errs, fc = ens.sequence_errors(data), ens.open_loop_forecast(data)
    for r, m in models.items():
        idx = (regions == r).nonzero().reshape(-1)
        torch.testing.assert_close(errs[idx], single_errors(m, data[idx]), atol=1e-5, rtol=1e-4)
        torch.testing.assert_close(fc[idx], open_loop_forecast(m, data[idx]), atol=1e-5, rtol=1e-4)
        plain = LSTMWorldModel(generator=torch.Generator().manual_seed(r), init_range=0.3)
        plain.fit_normalization(data)
        assert not torch.allclose(errs[idx], single_errors(plain, data[idx]), atol=1e-3)
