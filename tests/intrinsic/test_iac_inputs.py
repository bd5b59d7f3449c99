"""IAC.update and sample as a fuzzer would call them: invariants hold, bad inputs refused and change nothing."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from curio.intrinsic import IAC

unit = st.floats(0.0, 1.0)


@settings(max_examples=40, deadline=None)
@given(samples=st.lists(st.tuples(unit, unit, st.floats(0.0, 1e6), st.integers(1, 4)), min_size=1, max_size=30),
       kappa=st.integers(2, 6), seed=st.integers(0, 2**31))
def test_updates_keep_the_tree_a_partition_and_samples_in_the_box(samples, kappa, seed):
    iac = IAC(torch.zeros(2), torch.ones(2), kappa=kappa, tau=1, theta=2, seed=seed)
    for x, y, err, rows in samples:
        c = torch.tensor([x, y], dtype=torch.float32)
        rid = iac.update(c, c.repeat(rows, 1), err)
        assert iac.region_of(c) == rid
    owned = sorted(i for r in iac.regions for i in r.sample_ids)
    assert owned == list(range(len(samples)))  # each sample in exactly one leaf
    assert all(r.n_samples <= kappa or len({tuple(iac.commands[i].tolist()) for i in r.sample_ids}) == 1 for r in iac.regions)
    for _ in range(5):
        s = iac.sample()
        assert s.shape == (2,) and bool(((s >= 0) & (s <= 1)).all())
    state = iac.state_dict()
    twin = IAC(torch.zeros(2), torch.ones(2), kappa=kappa, tau=1, theta=2, seed=0)
    twin.load_state_dict(state)
    assert torch.equal(twin.sample(), iac.sample())


_bad_errors = st.one_of(st.floats(max_value=-1e-12), st.just(math.nan), st.just(math.inf), st.text(max_size=2),
                        st.booleans(), st.none(), st.just(torch.tensor([1.0, 2.0])), st.just(torch.tensor(True)))
_bad_commands = st.one_of(st.just(torch.zeros(3)), st.just(torch.zeros(1, 2)), st.just(torch.tensor([math.nan, 0.0])),
                          st.just(torch.tensor([2.0, 0.0])), st.just(torch.tensor([True, False])), st.just([0.5, 0.5]))
_bad_outcomes = st.one_of(st.just(torch.ones(0, 2)), st.just(torch.tensor(1.0)), st.just(torch.ones(3, 5)),
                          st.just(torch.full((3, 2), math.nan)), st.just(torch.ones(3, 2, dtype=torch.bool)), st.just("x"))


@settings(max_examples=60, deadline=None)
@given(which=st.sampled_from(["error", "command", "outcome"]), data=st.data())
def test_a_bad_update_is_refused_by_name_and_changes_nothing(which, data):
    iac = IAC(torch.zeros(2), torch.ones(2), kappa=3, tau=1, theta=2, seed=0)
    iac.update(torch.full((2,), 0.5), torch.ones(3, 2), 0.5)
    before = iac.state_dict()
    args = {"command": torch.full((2,), 0.25), "outcome": torch.ones(3, 2), "error": 0.1}
    args[which] = data.draw({"error": _bad_errors, "command": _bad_commands, "outcome": _bad_outcomes}[which])
    with pytest.raises(ValueError, match=which):
        iac.update(**args)
    after = iac.state_dict()
    assert after["errors"] == before["errors"] and torch.equal(after["commands"], before["commands"])


def test_empty_batches_are_answered_or_refused_clearly():
    iac = IAC(torch.zeros(2), torch.ones(2), kappa=3, tau=1, theta=2, seed=0)
    assert iac.regions_of(torch.empty(0, 2)).shape == (0,)
    with pytest.raises(ValueError, match="commands"):
        iac.regions_of(torch.empty(0, 3))
    with pytest.raises(ValueError, match="outcome"):
        iac.update(torch.zeros(2), torch.empty(0, 2), 0.0)


def test_a_malformed_saved_state_is_refused():
    iac = IAC(torch.zeros(2), torch.ones(2), kappa=3, tau=1, theta=2, seed=0)
    iac.update(torch.full((2,), 0.5), torch.ones(3, 2), 0.5)
    for mutate in (lambda s: s.update(generator_state=torch.zeros(3, dtype=torch.uint8)),
                   lambda s: s.update(errors=[-1.0]), lambda s: s["nodes"][0].update(samples=[7]),
                   lambda s: s.update(commands="x")):
        state = iac.state_dict()
        mutate(state)
        with pytest.raises(ValueError, match="state"):
            IAC(torch.zeros(2), torch.ones(2), kappa=3, tau=1, theta=2, seed=0).load_state_dict(state)
