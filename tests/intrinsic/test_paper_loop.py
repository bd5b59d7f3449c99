"""The paper's active loop, pinned push for push: IAC's commands, regions and errors on the real push env.

The values were recorded from a 24-push loop of each method below (a tiny LSTM, kappa 4, two updates a push) and
are kept as literals: any change to how the region tree grows, how a command is chosen or which random draws the
learner makes shows here as a different command, region or error.
"""

from __future__ import annotations

import pytest
import torch

from curio.envs import EPISODE_STEPS, PushCommandSpace, collect_pushes, make_push_env
from curio.experiments import interest_factory
from curio.intrinsic import CuriosityPolicy, LearnerOptions, RegionLearner
from curio.world_models import LSTMWorldModel

PINNED = {
    "active": (
        [(4, 60), (13, 109), (7, 80), (5, 108), (4, 106), (17, 71), (12, 99), (13, 92), (7, 106), (16, 64), (6, 76), (4, 107), (1, 117), (16, 116), (16, 108), (16, 117), (1, 106), (13, 105), (18, 87), (16, 113), (16, 103), (13, 99), (16, 115), (16, 119)],
        [0, 0, 0, 0, 2, 1, 1, 3, 4, 3, 1, 4, 5, 8, 8, 8, 5, 9, 12, 10, 13, 9, 16, 18],
        [0.1553, 0.313908, 3.06346, 3.56339, 6.32653, 1.79478, 11.8104, 12.6288, 5.1865, 3.50293, 4.30299, 5.11777, 6.72377, 0.0274782, 0.108724, 0.0694503, 6.18678, 0.382506, 2.01412, 0.0726507, 0.215852, 3.6884, 0.0619799, 0.0444155],
    ),
    "random_regions": (
        [(4, 60), (6, 84), (8, 119), (14, 110), (12, 89), (8, 79), (3, 110), (11, 101), (16, 107), (12, 112), (18, 74), (3, 78), (18, 119), (6, 62), (14, 70), (7, 89), (18, 110), (17, 63), (14, 84), (2, 116), (13, 62), (16, 107), (7, 101), (10, 99)],
        [0, 0, 0, 0, 1, 2, 3, 4, 2, 3, 2, 5, 8, 9, 4, 7, 12, 13, 16, 15, 17, 20, 19, 22],
        [0.1553, 3.96798, 6.17823, 3.97535, 8.06736, 2.26403, 0.0907164, 1.78056, 0.499911, 9.49416, 0.0971463, 4.58286, 2.24022, 4.35519, 2.39228, 5.11405, 2.34545, 1.85502, 2.17809, 2.40957, 9.41455, 0.409735, 5.56006, 6.05875],
    ),
    "active_own_spread_esplit_floor": (
        [(4, 60), (12, 116), (7, 80), (1, 118), (18, 62), (16, 105), (6, 99), (7, 109), (3, 84), (16, 64), (6, 76), (3, 98), (10, 99), (16, 116), (11, 105), (11, 79), (2, 95), (13, 97), (18, 87), (1, 65), (2, 65), (12, 68), (9, 89), (10, 68)],
        [0, 0, 0, 0, 1, 2, 2, 4, 1, 6, 6, 3, 3, 4, 7, 10, 10, 12, 9, 13, 13, 9, 15, 18],
        [0.1553, 8.85957, 3.10906, 7.04274, 0.0931371, 0.369127, 1.65013, 4.13292, 3.8058, 3.67196, 4.30028, 1.03824, 5.88691, 0.0354819, 2.31388, 1.69038, 1.23926, 6.07892, 2.05254, 0.0546033, 2.58671, 0.0591146, 4.16835, 9.20653],
    ),
}


@pytest.fixture(scope="module")
def tiny_model() -> LSTMWorldModel:
    pushes = collect_pushes([2, 17, 11, 5], [90.0, 90.0, 70.0, 100.0], num_workers=1, progress=False)
    model = LSTMWorldModel(hidden_size=4, generator=torch.Generator().manual_seed(0))
    model.fit_normalization(pushes)
    return model


@pytest.mark.parametrize("method", sorted(PINNED))
def test_a_short_loop_chooses_the_pinned_commands_regions_and_errors(tiny_model, method: str) -> None:
    options = LearnerOptions(kappa=4, updates_per_push=2, batch_size=2, n_candidates=50)
    learner = RegionLearner(tiny_model, PushCommandSpace(), options, seed=7, interest=interest_factory(method))
    env = make_push_env()
    policy = CuriosityPolicy(learner)
    for _ in range(24):
        learner.observe(env.rollout(EPISODE_STEPS, policy))
    commands, regions, errors = PINNED[method]
    assert [(h["position"], round(h["theta_deg"])) for h in learner.history] == commands
    assert all(abs(h["theta_deg"] - round(h["theta_deg"])) < 1e-3 for h in learner.history)
    assert [h["region"] for h in learner.history] == regions
    assert [h["error"] for h in learner.history] == pytest.approx(errors, rel=1e-5)
