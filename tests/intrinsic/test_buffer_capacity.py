"""A region's replay buffer holds every push of the region: a full one refuses the next push, never overwrites."""

from __future__ import annotations

import pytest
import torch

from curio.envs import PushCommandSpace, collect_pushes
from curio.intrinsic import LearnerOptions, RegionLearner
from curio.world_models import LSTMWorldModel


@pytest.fixture(scope="module")
def pushes():
    return collect_pushes([2, 2, 2, 17, 11], [90.0, 90.0, 90.0, 90.0, 70.0], num_workers=1, progress=False)


def _learner(pushes, **options) -> RegionLearner:
    m = LSTMWorldModel(generator=torch.Generator().manual_seed(0))
    m.fit_normalization(pushes)
    opts = LearnerOptions(kappa=3, updates_per_push=1, batch_size=2, **options)
    return RegionLearner(m, PushCommandSpace(), opts, seed=0)


def test_a_full_buffer_refuses_the_next_push_and_leaves_the_learner_as_it_was(pushes):
    # three pushes of one command: Gamma finds no cut, so region 0 keeps them all
    learner = _learner(pushes, buffer_capacity=2)
    learner.observe(pushes[0])
    learner.observe(pushes[1])
    before = learner.state_dict()
    with pytest.raises(ValueError, match=r"region 0's replay buffer is full \(2 pushes, LearnerOptions.buffer_capacity\)"):
        learner.observe(pushes[2])
    assert len(learner.buffers[0]) == 2 and learner.iac.n_samples == 2 and len(learner.history) == 2
    # the stored pushes are the first two, in order (nothing was overwritten)
    stored = learner.buffers[0].storage[torch.arange(2)]["next", "polyflap_pose"]
    assert torch.equal(stored, torch.stack([pushes[0]["next", "polyflap_pose"], pushes[1]["next", "polyflap_pose"]]))
    after = learner.state_dict()
    assert after["history"] == before["history"] and torch.equal(after["generator"], before["generator"])


def test_a_buffer_large_enough_keeps_every_push_through_a_split(pushes):
    learner = _learner(pushes, buffer_capacity=4)
    for i in range(5):
        learner.observe(pushes[i])
    # every push is in exactly one leaf's buffer, and each leaf holds as many pushes as its interest-model region
    assert sum(len(b) for b in learner.buffers.values()) == 5
    assert {r.id: r.n_samples for r in learner.iac.regions} == {k: len(b) for k, b in learner.buffers.items()}


def test_a_state_whose_buffer_exceeds_the_capacity_is_refused(pushes):
    learner = _learner(pushes, buffer_capacity=2)
    learner.observe(pushes[0])
    learner.observe(pushes[1])
    state = learner.state_dict()
    state["buffers"][0] = torch.stack([pushes[0], pushes[1], pushes[3]])  # tampered: more pushes than the options allow
    fresh = _learner(pushes, buffer_capacity=2)
    with pytest.raises(ValueError, match=r"region 0's buffer holds 3 pushes, more than LearnerOptions.buffer_capacity \(2\)"):
        fresh.load_state_dict(state)
    assert len(fresh.buffers[0]) == 0 and fresh.iac.n_samples == 0  # left as it was
