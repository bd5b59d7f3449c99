"""Tests of the IAC interest model (curio.intrinsic)."""

from __future__ import annotations

import io
import math

import pytest
import torch

from curio.intrinsic import (
    EMPTY_REGION_SCORE,
    IAC,
    IACOptions,
    InterestModel,
    SplitEvent,
    learning_progress,
    windows_from_kappa,
)


def _box(d: int) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.zeros(d, dtype=torch.float64), torch.ones(d, dtype=torch.float64)


def _outcome(command: torch.Tensor, k: int = 2, t: int = 4) -> torch.Tensor:
    """A deterministic outcome [t, k] depending on the command."""
    base = torch.stack([command.sum() * (j + 1) for j in range(k)])
    steps = torch.arange(t, dtype=command.dtype).unsqueeze(1)
    return base + 0.1 * steps * (1.0 + command[0])


def _run(iac: IAC, steps: int) -> list[tuple[list[float], int, bool]]:
    out = []
    for _ in range(steps):
        c = iac.sample()
        err = float((c - 0.3).abs().sum()) / (1 + iac.n_samples)
        rid = iac.update(c, _outcome(c), err)
        out.append((c.tolist(), rid, bool(iac.last_sample_random)))
    return out


def _sigma(rows: torch.Tensor) -> float:
    """The paper's sigma(S): mean squared distance of the vectors to their mean."""
    return float(((rows - rows.mean(0)) ** 2).sum(-1).mean())


def _brute_force_cut(commands: torch.Tensor, outcomes: list[torch.Tensor]) -> tuple[int, float, float]:
    """Criterion Γ by exhaustive search: (dim, value, cost)."""
    best = (-1, math.nan, math.inf)
    n, d = commands.shape
    for c in range(d):
        vals = sorted(set(commands[:, c].tolist()))
        for a, b in zip(vals[:-1], vals[1:]):
            v = (a + b) / 2
            left = [i for i in range(n) if commands[i, c] < v]
            right = [i for i in range(n) if commands[i, c] >= v]
            s1 = _sigma(torch.cat([outcomes[i] for i in left]))
            s2 = _sigma(torch.cat([outcomes[i] for i in right]))
            cost = len(left) * s1 + len(right) * s2
            if cost < best[2]:
                best = (c, v, cost)
    return best


# ------------------------------------------------------------------ epsilon


def test_epsilon_share_within_binomial_bound() -> None:
    n, p = 2000, 0.3
    iac = IAC(*_box(2), kappa=4, tau=1, theta=1, epsilon=p, n_candidates=20, seed=1)
    randoms = 0
    for _ in range(n):
        iac.sample()
        randoms += bool(iac.last_sample_random)
    z = 3.2905  # two-sided 99.9% normal quantile
    half = z * math.sqrt(n * p * (1 - p))
    assert abs(randoms - n * p) <= half


@pytest.mark.parametrize("epsilon, expected", [(0.0, False), (1.0, True)])
def test_epsilon_extremes(epsilon: float, expected: bool) -> None:
    iac = IAC(*_box(3), kappa=3, tau=1, theta=2, epsilon=epsilon, n_candidates=10, seed=2)
    assert iac.last_sample_random is None
    for _ in range(200):
        c = iac.sample()
        assert iac.last_sample_random is expected
        iac.update(c, _outcome(c), float(c.sum()))


def test_random_pick_uses_candidate_sampler() -> None:
    calls: list[int] = []

    def sampler(n: int, g: torch.Generator) -> torch.Tensor:
        calls.append(n)
        return torch.randint(0, 3, (n, 2), generator=g).to(torch.float64) / 2

    opts = dict(kappa=4, tau=1, theta=1, n_candidates=7, seed=0, candidate_sampler=sampler)
    iac = IAC(*_box(2), epsilon=1.0, **opts)
    for _ in range(20):
        c = iac.sample()
        assert set(c.tolist()) <= {0.0, 0.5, 1.0}
    assert calls == [1] * 20
    iac = IAC(*_box(2), epsilon=0.0, **opts)
    calls.clear()
    iac.sample()
    assert calls == [7]


# ------------------------------------------------------------------ splits


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_split_matches_brute_force(seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    kappa = 9
    commands = torch.rand(kappa + 1, 3, generator=g, dtype=torch.float64)
    if seed % 2:  # repeated values in a dimension exercise the distinct-value rule
        commands[:, 1] = torch.randint(0, 3, (kappa + 1,), generator=g).to(torch.float64) / 2
    outcomes = [
        torch.randn(int(torch.randint(2, 6, (1,), generator=g)), 2, generator=g, dtype=torch.float64)
        + 3 * commands[i, seed % 3]
        for i in range(kappa + 1)
    ]
    iac = IAC(*_box(3), kappa=kappa, tau=1, theta=1, seed=0)
    for i in range(kappa):
        assert iac.update(commands[i], outcomes[i], 1.0) == 0
    assert iac.events == []
    iac.update(commands[kappa], outcomes[kappa], 1.0)
    (event,) = iac.events
    dim, value, cost = _brute_force_cut(commands, outcomes)
    assert event.dim == dim
    assert event.value == pytest.approx(value, abs=1e-12)
    left = [i for i in range(kappa + 1) if commands[i, event.dim] < event.value]
    right = [i for i in range(kappa + 1) if commands[i, event.dim] >= event.value]
    got = len(left) * _sigma(torch.cat([outcomes[i] for i in left])) + len(right) * _sigma(
        torch.cat([outcomes[i] for i in right])
    )
    assert got == pytest.approx(cost, rel=1e-9, abs=1e-12)
    assert event.left_indices == tuple(left)
    assert event.right_indices == tuple(right)


def test_no_split_when_all_commands_equal() -> None:
    iac = IAC(*_box(2), kappa=3, tau=1, theta=1, seed=0)
    c = torch.tensor([0.25, 0.75], dtype=torch.float64)
    g = torch.Generator().manual_seed(0)
    for _ in range(10):
        assert iac.update(c, torch.randn(3, 2, generator=g), 1.0) == 0
    assert [r.id for r in iac.regions] == [0]
    assert iac.regions[0].n_samples == 10
    # A distinct command makes the cut possible; the equal commands stay together.
    other = torch.tensor([0.25, 0.9], dtype=torch.float64)
    rid = iac.update(other, torch.randn(3, 2, generator=g), 1.0)
    (event,) = iac.events
    assert (event.dim, event.right_indices, event.right) == (1, (10,), rid)
    assert event.value == pytest.approx(0.825)
    assert iac.node(event.left).n_samples == 10


def test_children_inherit_histories_and_divide_samples() -> None:
    kappa = 5
    iac = IAC(*_box(2), kappa=kappa, tau=1, theta=2, seed=0)
    seen: list[SplitEvent] = []
    iac.add_split_callback(seen.append)
    xs = [0.1, 0.8, 0.2, 0.9, 0.15, 0.85]
    ids = []
    for i, x in enumerate(xs):
        c = torch.tensor([x, 0.5], dtype=torch.float64)
        out = torch.full((3, 2), 0.0 if x < 0.5 else 10.0, dtype=torch.float64)
        ids.append(iac.update(c, out, 1.0 + i))
    assert seen == iac.events and len(seen) == 1
    ev = seen[0]
    assert (ev.parent, ev.left, ev.right, ev.dim) == (0, 1, 2, 0)
    assert 0.2 < ev.value < 0.8
    assert ev.left_indices == (0, 2, 4) and ev.right_indices == (1, 3, 5)
    parent = iac.node(0)
    assert not parent.is_leaf and parent.children == (1, 2)
    # The parent's histories are frozen at the split; they are those before the 6th error.
    assert parent.errors == tuple(1.0 + i for i in range(kappa))
    assert len(parent.lp_history) == kappa
    left, right = iac.node(1), iac.node(2)
    # Left child holds no new error: exactly the parent's histories.
    assert left.errors == parent.errors and left.lp_history == parent.lp_history
    # Right child got the triggering sample: parent's histories plus one entry.
    assert ids[-1] == 2
    assert right.errors == parent.errors + (1.0 + kappa,)
    assert right.lp_history[:-1] == parent.lp_history
    assert right.lp_history[-1] == pytest.approx(learning_progress(right.errors, tau=1, theta=2))
    # The samples are divided exactly by the cut, in insertion order.
    assert left.sample_ids == tuple(parent.sample_ids[i] for i in ev.left_indices) == (0, 2, 4)
    assert right.sample_ids == tuple(parent.sample_ids[i] for i in ev.right_indices) == (1, 3, 5)
    cmds = iac.commands
    assert (cmds[list(left.sample_ids), 0] < ev.value).all()
    assert (cmds[list(right.sample_ids), 0] >= ev.value).all()
    # Boxes and cuts.
    assert left.high[0] == ev.value and right.low[0] == ev.value
    assert left.cuts == ((0, ev.value, "left"),) and right.cuts == ((0, ev.value, "right"),)
    assert (left.parent, right.parent) == (0, 0)


def test_children_with_own_histories_keep_their_samples_errors_only() -> None:
    """``histories="own"``: a new region's errors are its own samples', so a region split off a
    mixed parent does not show the parent's errors falling away as learning progress."""
    iac = IAC(*_box(2), kappa=5, tau=1, theta=2, seed=0, histories="own")
    xs = [0.1, 0.8, 0.2, 0.9, 0.15, 0.85]
    errs = [0.9, 0.01, 0.8, 0.02, 0.7, 0.03]  # left: hard and improving; right: easy
    for x, e in zip(xs, errs):
        out = torch.full((3, 2), 0.0 if x < 0.5 else 10.0, dtype=torch.float64)
        iac.update(torch.tensor([x, 0.5], dtype=torch.float64), out, e)
    left, right = iac.node(1), iac.node(2)
    assert left.errors == (0.9, 0.8, 0.7) and right.errors == (0.01, 0.02, 0.03)
    assert right.lp_history == tuple(pytest.approx(learning_progress(right.errors[: k + 1], tau=1, theta=2))
                                     for k in range(3))
    # The paper's inheritance gives the easy region a large false "progress" (the parent's 0.7 falling to 0.02).
    paper = IAC(*_box(2), kappa=5, tau=1, theta=2, seed=0)
    for model in (iac, paper):
        if model is paper:
            for x, e in zip(xs, errs):
                out = torch.full((3, 2), 0.0 if x < 0.5 else 10.0, dtype=torch.float64)
                paper.update(torch.tensor([x, 0.5], dtype=torch.float64), out, e)
        model.update(torch.tensor([0.95, 0.5], dtype=torch.float64), torch.full((3, 2), 10.0, dtype=torch.float64), 0.02)
    assert iac.node(2).errors == (0.01, 0.02, 0.03, 0.02) and iac.node(2).learning_progress == pytest.approx(0.0)
    assert paper.node(2).errors == (*errs[:5], 0.03, 0.02)
    assert paper.node(2).learning_progress == pytest.approx((0.7 + 0.03) / 2 - (0.03 + 0.02) / 2)
    # The option is part of the state and survives a round trip; older states (without it) inherit.
    state = iac.state_dict()
    assert state["options"]["histories"] == "own"
    again = IAC(*_box(2), kappa=5, tau=1, theta=2, seed=1)
    again.load_state_dict(state)
    assert again.options.histories == "own"
    del state["options"]["histories"]
    again.load_state_dict(state)
    assert again.options.histories == "inherit"
    with pytest.raises(ValueError, match="histories"):
        IAC(*_box(2), kappa=5, tau=1, theta=2, histories="copy")


def test_boundary_rule_and_region_of() -> None:
    iac = IAC(torch.tensor([0.0]), torch.tensor([4.0]), kappa=2, tau=1, theta=1, seed=0)
    for x in (1.0, 3.0, 1.0):
        iac.update(torch.tensor([x]), torch.tensor([[x]]), 1.0)
    (ev,) = iac.events
    assert ev.value == 2.0
    assert iac.region_of(torch.tensor([2.0])) == ev.right  # >= v goes right
    assert iac.region_of(torch.nextafter(torch.tensor([2.0]), torch.tensor([0.0]))) == ev.left
    assert iac.region_of(torch.tensor([0.0])) == ev.left
    assert iac.region_of(torch.tensor([4.0])) == ev.right  # closed outer box


def _sorted_sigma_cut(commands: torch.Tensor, outcomes: list[torch.Tensor]) -> tuple[int, float, float]:
    """Criterion Γ by exhaustive search over every cut, each side's sigma computed from its rows (two-pass)."""
    best = (-1, math.nan, math.inf)
    for c in range(commands.shape[1]):
        order = torch.argsort(commands[:, c], stable=True)
        xs = commands[order, c]
        rows = [outcomes[int(i)] for i in order]
        for pos in range(len(xs) - 1):
            if not xs[pos + 1] > xs[pos]:
                continue
            cost = (pos + 1) * _sigma(torch.cat(rows[: pos + 1])) + (len(xs) - pos - 1) * _sigma(torch.cat(rows[pos + 1 :]))
            if cost < best[2]:
                best = (c, float((xs[pos] + xs[pos + 1]) / 2), cost)
    return best


def test_split_search_over_hundreds_of_samples_finds_the_exhaustive_best_cut() -> None:
    # kappa=400 holds the 400 random commands in one region; the 401st update searches all 7 x 400 cuts
    # of 401 samples of 30 outcome rows each (the vectorised search, against an exhaustive one). The outcomes
    # drift with dimension 3, so the best cut is there (measured: at 0.494).
    iac = IAC(*_box(7), kappa=400, tau=1, theta=1, seed=0)
    g = torch.Generator().manual_seed(0)
    commands = torch.rand(401, 7, generator=g, dtype=torch.float64)
    outcomes = [torch.randn(30, 12, generator=g, dtype=torch.float64) + 0.5 * commands[i, 3] for i in range(401)]
    for i in range(400):
        assert iac.update(commands[i], outcomes[i], 1.0) == 0
    assert iac.events == []
    iac.update(commands[400], outcomes[400], 1.0)
    (event,) = iac.events
    dim, value, _ = _sorted_sigma_cut(commands, outcomes)
    assert dim == 3 and (event.dim, event.value) == (dim, pytest.approx(value, abs=1e-12))
    assert event.left_indices == tuple(i for i in range(401) if commands[i, dim] < event.value)
    assert len(event.left_indices) + len(event.right_indices) == 401


# ------------------------------------------------------------------ learning progress


def test_learning_progress_hand_computed() -> None:
    errors = [10.0, 8.0, 7.0, 4.0, 4.0, 1.0]
    expected = [0.0, 0.0, 5 / 3, 8 / 3, 10 / 3, 10 / 3]
    got = [learning_progress(errors[: i + 1], tau=2, theta=3) for i in range(len(errors))]
    assert got == pytest.approx(expected)
    assert learning_progress(torch.tensor(errors), tau=2, theta=3) == pytest.approx(10 / 3)
    # The same series through IAC.update (no split: kappa is large).
    iac = IAC(*_box(1), kappa=100, tau=2, theta=3, seed=0)
    for e in errors:
        iac.update(torch.rand(1, dtype=torch.float64), torch.zeros(2, 2), e)
    (region,) = iac.regions
    assert region.errors == tuple(errors)
    assert region.lp_history == pytest.approx(expected)
    assert region.learning_progress == pytest.approx(10 / 3)
    # Full windows: a longer sequence, eps_then - eps_now.
    errs = [float(x) for x in range(20, 0, -1)]
    assert learning_progress(errs, tau=4, theta=7) == pytest.approx(4.0)


@pytest.mark.parametrize("errors", [
    [1.0, float("nan"), 0.5], [1.0, float("inf")], torch.zeros(2, 3), "123", 5, [True, 0.5], [[1.0], [2.0]],
    torch.tensor([True, False]),
])
def test_learning_progress_refuses_what_is_no_history_of_finite_errors(errors) -> None:
    with pytest.raises(ValueError, match="errors must be"):
        learning_progress(errors, tau=1, theta=1)


def test_learning_progress_takes_any_flat_sequence_of_numbers() -> None:
    import numpy as np
    assert learning_progress(np.array([3.0, 2.0, 1.0]), tau=1, theta=1) == pytest.approx(1.0)
    assert learning_progress((3, 2, 1), tau=1, theta=1) == pytest.approx(1.0)
    assert learning_progress([], tau=1, theta=1) == 0.0


def test_windows_from_kappa() -> None:
    assert windows_from_kappa(11) == (4, 7)
    assert windows_from_kappa(27) == (10, 17)
    assert windows_from_kappa(2) == (1, 1)
    iac = IAC.from_kappa(*_box(2), kappa=5, epsilon=0.1, seed=0)
    assert (iac.options.kappa, iac.options.tau, iac.options.theta, iac.options.epsilon) == (5, 2, 3, 0.1)
    with pytest.raises(ValueError, match="tau"):
        IAC.from_kappa(*_box(2), kappa=5, tau=1)


def _two_regions(lp_left_high: bool) -> tuple[IAC, int, int]:
    iac = IAC(*_box(1), kappa=10, tau=1, theta=1, epsilon=0.0, n_candidates=200, seed=3)
    for x in (0.05, 0.6, 0.1, 0.7, 0.15, 0.75, 0.2, 0.8, 0.25, 0.9, 0.95):
        iac.update(torch.tensor([x], dtype=torch.float64), torch.tensor([[0.0 if x < 0.5 else 5.0]]), 1.0)
    (ev,) = iac.events
    falling, rising = (0.15, 0.85) if lp_left_high else (0.85, 0.15)
    for i, e in enumerate([0.9, 0.5, 0.1]):
        iac.update(torch.tensor([falling + 0.01 * i], dtype=torch.float64), torch.tensor([[0.0]]), e)
        iac.update(torch.tensor([rising + 0.01 * i], dtype=torch.float64), torch.tensor([[0.0]]), 1.0 + i)
    return iac, ev.left, ev.right


@pytest.mark.parametrize("lp_left_high", [True, False])
def test_greedy_choice_picks_highest_learning_progress(lp_left_high: bool) -> None:
    iac, left, right = _two_regions(lp_left_high)
    assert len(iac.regions) == 2
    best, worst = (left, right) if lp_left_high else (right, left)
    assert iac.node(best).learning_progress == pytest.approx(0.4)
    assert iac.node(worst).learning_progress == pytest.approx(-1.0)
    assert iac.interest(best) > iac.interest(worst)
    for _ in range(100):
        c = iac.sample()
        assert iac.last_sample_random is False
        assert iac.region_of(c) == best


def test_regions_not_visited_keep_their_values() -> None:
    iac, left, right = _two_regions(True)
    before = iac.node(right)
    for e in (3.0, 2.0):
        assert iac.update(torch.tensor([0.05], dtype=torch.float64), torch.tensor([[0.0]]), e) == left
    assert iac.node(left).errors[-2:] == (3.0, 2.0)
    assert len(iac.regions) == 2
    after = iac.node(right)
    assert (after.errors, after.lp_history, after.learning_progress) == (
        before.errors,
        before.lp_history,
        before.learning_progress,
    )


def test_empty_region_scores_minus_1e5() -> None:
    iac = IAC(*_box(2), kappa=4, tau=1, theta=1, epsilon=0.0, n_candidates=50, seed=0)
    assert iac.interest(0) == EMPTY_REGION_SCORE == -1e5
    c = iac.sample()  # all candidates tie at -1e5: a random one
    assert iac.last_sample_random is False and ((c >= 0) & (c < 1)).all()
    iac.update(c, torch.zeros(1, 2), 1.0)
    assert iac.interest(0) == 0.0


# ------------------------------------------------------------------ region ids, validation


@pytest.mark.parametrize("d", [1, 4])
def test_region_of_agrees_and_non_push_boxes(d: int) -> None:
    low = -torch.arange(1, d + 1, dtype=torch.float32)
    high = torch.arange(1, d + 1, dtype=torch.float32) * 2
    iac = IAC(low, high, kappa=5, tau=2, theta=3, epsilon=0.3, n_candidates=64, seed=d)
    ids = []
    for _ in range(150):
        c = iac.sample()
        assert c.shape == (d,) and c.dtype == torch.float32
        assert ((c >= low) & (c <= high)).all()
        ids.append(iac.update(c, _outcome(c, k=3, t=2), float(c.abs().sum())))
    assert len(iac.events) >= 5
    regions = iac.regions
    # Every sample sits in the leaf its update returned until that leaf splits;
    # now each command maps to the leaf that holds its sample id.
    holder = {sid: r.id for r in regions for sid in r.sample_ids}
    assert sorted(holder) == list(range(150))
    cmds = iac.commands
    assert [iac.region_of(cmds[i]) for i in range(150)] == [holder[i] for i in range(150)]
    assert iac.regions_of(cmds).tolist() == [holder[i] for i in range(150)]
    # The last returned id is a current leaf that holds the last sample.
    assert holder[149] == ids[-1]
    # Leaves tile the box: their volumes add up; ids are unique and increasing.
    vol = sum(float((r.high - r.low).prod()) for r in regions)
    assert vol == pytest.approx(float((high - low).prod()), rel=1e-5)
    assert iac.n_nodes == 1 + 2 * len(iac.events)
    for ev_i, ev in enumerate(iac.events):
        assert (ev.left, ev.right) == (2 * ev_i + 1, 2 * ev_i + 2)
    for r in regions:
        inside = ((cmds >= r.low) & (cmds < r.high) | (cmds == high)).all(1)
        assert set(torch.nonzero(inside).flatten().tolist()) == set(r.sample_ids)


def _raises(match: str, fn, *args, **kwargs) -> None:  # noqa: ANN001
    with pytest.raises(ValueError, match=match):
        fn(*args, **kwargs)


def test_constructor_validation() -> None:
    lo, hi = _box(2)
    ok = dict(kappa=4, tau=1, theta=1)
    _raises("low", IAC, lo.reshape(1, 2), hi, **ok)
    _raises("low", IAC, torch.zeros(0), torch.zeros(0), **ok)
    _raises("low", IAC, [0.0, 0.0], hi, **ok)
    _raises("low and high", IAC, lo, torch.ones(3), **ok)
    _raises("low", IAC, torch.tensor([0.0, math.nan]), hi, **ok)
    _raises("high", IAC, lo, torch.tensor([1.0, math.inf]), **ok)
    _raises("low must be < high", IAC, lo, torch.tensor([1.0, 0.0]), **ok)
    _raises("low must be < high", IAC, hi, hi, **ok)
    _raises("kappa", IAC, lo, hi, kappa=1, tau=1, theta=1)
    _raises("kappa", IAC, lo, hi, kappa=2.5, tau=1, theta=1)
    _raises("kappa", IAC, lo, hi, kappa=True, tau=1, theta=1)
    _raises("tau", IAC, lo, hi, kappa=4, tau=0, theta=1)
    _raises("theta", IAC, lo, hi, kappa=4, tau=1, theta=0)
    _raises("epsilon", IAC, lo, hi, epsilon=-0.1, **ok)
    _raises("epsilon", IAC, lo, hi, epsilon=1.5, **ok)
    _raises("epsilon", IAC, lo, hi, epsilon=math.nan, **ok)
    _raises("n_candidates", IAC, lo, hi, n_candidates=0, **ok)
    _raises("candidate_sampler", IAC, lo, hi, candidate_sampler=3, **ok)
    _raises("seed", IAC, lo, hi, seed=1.5, **ok)
    _raises("seed", IAC, lo, hi, seed=-1, **ok)
    _raises("seed", IAC, lo, hi, seed=2**64, **ok)
    _raises("seed", IAC, lo, hi, seed=True, **ok)
    _raises("seed and generator", IAC, lo, hi, seed=1, generator=torch.Generator(), **ok)
    _raises("generator", IAC, lo, hi, generator="g", **ok)
    with pytest.raises(ValueError, match="kappa"):
        IACOptions(kappa=0, tau=1, theta=1)
    assert isinstance(IAC(lo, hi, **ok), InterestModel)


def test_update_and_lookup_validation() -> None:
    iac = IAC(*_box(2), kappa=4, tau=1, theta=1, seed=0)
    c = torch.tensor([0.5, 0.5])
    _raises("command", iac.update, torch.zeros(3), torch.zeros(1, 2), 1.0)
    _raises("command", iac.update, torch.tensor([0.5, math.nan]), torch.zeros(1, 2), 1.0)
    _raises("command", iac.update, torch.tensor([0.5, 1.5]), torch.zeros(1, 2), 1.0)
    _raises("command", iac.update, [0.5, 0.5], torch.zeros(1, 2), 1.0)
    _raises("outcome", iac.update, c, torch.tensor(1.0), 1.0)
    _raises("outcome", iac.update, c, torch.zeros(0, 2), 1.0)
    _raises("outcome", iac.update, c, torch.tensor([[math.nan, 0.0]]), 1.0)
    _raises("error", iac.update, c, torch.zeros(1, 2), math.nan)
    _raises("error", iac.update, c, torch.zeros(1, 2), torch.zeros(2))
    _raises("error", iac.update, c, torch.zeros(1, 2), "1")
    assert iac.n_samples == 0  # nothing recorded by rejected updates
    iac.update(c, torch.zeros(5, 2), torch.tensor(1.0))
    _raises("outcome", iac.update, c, torch.zeros(5, 3), 1.0)
    _raises("command", iac.region_of, torch.zeros(1, 2))
    _raises("commands", iac.regions_of, torch.zeros(2))
    _raises("node_id", iac.node, 5)
    _raises("fn", iac.add_split_callback, None)

    def bad(n: int, g: torch.Generator) -> torch.Tensor:
        return torch.zeros(n, 3)

    iac2 = IAC(*_box(2), kappa=4, tau=1, theta=1, seed=0, candidate_sampler=bad)
    _raises("candidate_sampler", iac2.sample)


# ------------------------------------------------------------------ determinism, persistence


def test_same_seed_same_sequence() -> None:
    a = _run(IAC(*_box(3), kappa=4, tau=2, theta=2, n_candidates=32, seed=7), 80)
    b = _run(IAC(*_box(3), kappa=4, tau=2, theta=2, n_candidates=32, seed=7), 80)
    c = _run(IAC(*_box(3), kappa=4, tau=2, theta=2, n_candidates=32, seed=8), 80)
    assert a == b
    assert a != c
    g1, g2 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    d = _run(IAC(*_box(3), kappa=4, tau=2, theta=2, n_candidates=32, generator=g1), 30)
    e = _run(IAC(*_box(3), kappa=4, tau=2, theta=2, n_candidates=32, generator=g2), 30)
    assert d == e


def _region_key(r) -> tuple:  # noqa: ANN001
    return (r.id, r.low.tolist(), r.high.tolist(), r.parent, r.cuts, r.sample_ids, r.errors, r.lp_history)


def test_state_dict_round_trip_continues_identically() -> None:
    def sampler(n: int, g: torch.Generator) -> torch.Tensor:
        pos = torch.randint(0, 4, (n, 1), generator=g).to(torch.float64) / 3
        ang = torch.rand(n, 1, generator=g, dtype=torch.float64)
        return torch.cat([pos, ang], 1)

    lo, hi = _box(2)
    iac = IAC(lo, hi, kappa=4, tau=1, theta=2, n_candidates=64, seed=11, candidate_sampler=sampler)
    _run(iac, 50)
    assert len(iac.events) > 0
    buf = io.BytesIO()
    torch.save(iac.state_dict(), buf)
    buf.seek(0)
    state = torch.load(buf, weights_only=True)
    clone = IAC(lo, hi, kappa=9, tau=3, theta=3, n_candidates=5, seed=999, candidate_sampler=sampler)
    clone.load_state_dict(state)
    assert clone.options == iac.options
    assert [_region_key(r) for r in clone.regions] == [_region_key(r) for r in iac.regions]
    assert clone.events == iac.events
    assert _run(iac, 50) == _run(clone, 50)
    s1, s2 = iac.state_dict(), clone.state_dict()
    assert s1["errors"] == s2["errors"] and s1["events"] == s2["events"]
    assert torch.equal(s1["commands"], s2["commands"])
    assert torch.equal(s1["generator_state"], s2["generator_state"])
    for n1, n2 in zip(s1["nodes"], s2["nodes"]):
        assert torch.equal(n1.pop("low"), n2.pop("low")) and torch.equal(n1.pop("high"), n2.pop("high"))
        assert n1 == n2
    _raises("state", clone.load_state_dict, {"version": 0})
    _raises("state", clone.load_state_dict, {"version": 1})


def test_state_dict_is_a_copy() -> None:
    iac = IAC(*_box(2), kappa=4, tau=1, theta=1, n_candidates=8, seed=0)
    _run(iac, 10)
    state = iac.state_dict()
    n_errors = len(state["errors"])
    _run(iac, 10)
    assert len(state["errors"]) == n_errors == 10


# ------------------------------------------------------------- pick="spread"


def test_spread_pick_fills_the_gaps_of_its_region() -> None:
    """``pick="spread"``: a greedy choice returns the candidate farthest from its region's samples, so one
    region chosen again and again is covered evenly; ``"random"`` (the paper's) bunches where chance falls."""
    lo, hi = torch.zeros(1, dtype=torch.float64), torch.ones(1, dtype=torch.float64)

    def fill(pick: str, seed: int) -> list[float]:
        iac = IAC(lo, hi, kappa=100, tau=1, theta=1, epsilon=0.0, n_candidates=2000, seed=seed, pick=pick)
        for x in (0.1, 0.2):
            iac.update(torch.tensor([x], dtype=torch.float64), torch.zeros(2, 1), 1.0)
        picks = []
        for _ in range(8):
            c = iac.sample()
            iac.update(c, torch.zeros(2, 1), 1.0)
            picks.append(float(c))
        return picks

    spread = fill("spread", 0)
    assert spread[0] > 0.99  # the farthest candidate from 0.1 and 0.2 lies at the box's far end
    assert 0.55 < spread[1] < 0.65  # then the middle of the widest gap, (0.2, 1.0)
    widest = {}
    for pick in ("spread", "random"):
        gaps = []
        for seed in range(5):
            xs = sorted([0.0, 0.1, 0.2, *fill(pick, seed), 1.0])
            gaps.append(max(b - a for a, b in zip(xs, xs[1:])))
        widest[pick] = gaps
    # Farthest-point picks halve the widest gap each round: after 8, none is wider than 0.2 (a tie at 0.1 from
    # the samples may go to the box's edge); 8 random picks leave gaps of 0.19-0.33 on these seeds.
    assert max(widest["spread"]) < 0.201 and sum(widest["random"]) / 5 > 0.25


def test_spread_pick_keeps_the_choice_of_region_and_its_state() -> None:
    lo, hi = _box(2)
    a = IAC(lo, hi, kappa=4, tau=1, theta=2, n_candidates=64, seed=3)
    b = IAC(lo, hi, kappa=4, tau=1, theta=2, n_candidates=64, seed=3, pick="spread")
    ra, rb = _run(a, 40), _run(b, 40)
    assert ra != rb and [x for _, _, x in ra] == [x for _, _, x in rb]  # the same epsilon draws, other commands
    assert b.options.pick == "spread" and "pick='spread'" in repr(b) and "pick" not in repr(a)
    clone = IAC(lo, hi, kappa=4, tau=1, theta=2, seed=0)
    clone.load_state_dict(b.state_dict())
    assert clone.options.pick == "spread" and _run(clone, 20) == _run(b, 20)
    old = a.state_dict()
    del old["options"]["pick"]  # a state written before the option: the paper's pick
    clone.load_state_dict(old)
    assert clone.options.pick == "random"
    for bad in ("farthest", None, 1):
        _raises("pick", IAC, lo, hi, kappa=4, tau=1, theta=1, pick=bad)


def test_young_halved_reads_short_histories_with_half_the_delay() -> None:
    """``young="halved"``: a history of 2 to tau errors has a signed progress (delay n // 2); longer ones and the
    one-error history read as the paper's."""
    from curio.intrinsic._iac import _region_progress

    errs = [10.0, 8.0, 7.0, 4.0, 4.0, 1.0, 3.0, 2.0]
    halved, paper = IACOptions(kappa=8, tau=4, theta=3, young="halved"), IACOptions(kappa=8, tau=4, theta=3)
    got = [_region_progress(errs[:n], halved) for n in range(1, 9)]
    assert got[0] == 0.0
    assert got[1] == pytest.approx(10.0 - 9.0)  # n=2, delay 1: mean(10) - mean(10, 8)
    assert got[2] == pytest.approx(9.0 - 25.0 / 3)  # n=3, delay 1: mean(10, 8) - mean(10, 8, 7)
    assert got[3] == pytest.approx(9.0 - 19.0 / 3)  # n=4, delay 2: mean(10, 8) - mean(8, 7, 4)
    assert got[4:] == [pytest.approx(learning_progress(errs[:n], tau=4, theta=3)) for n in range(5, 9)]
    assert [_region_progress(errs[:n], paper) for n in range(1, 5)] == [0.0] * 4


def test_young_halved_gives_a_new_own_region_a_signed_progress() -> None:
    """With own histories a region split off with a few samples has progress 0 in the paper's reading; halved, the
    fall of its own errors shows, and the option survives a state round trip (older states read "zero")."""
    lo, hi = _box(2)
    xs = [0.1, 0.8, 0.2, 0.9, 0.85, 0.95, 0.82]
    errs = [0.9, 0.05, 0.5, 0.05, 0.05, 0.05, 0.05]  # left (2 samples): falling; right: flat
    models = {}
    for young in ("zero", "halved"):
        iac = IAC(lo, hi, kappa=6, tau=3, theta=3, seed=0, histories="own", young=young)
        for x, e in zip(xs, errs):
            out = torch.full((3, 2), 0.0 if x < 0.5 else 10.0, dtype=torch.float64)
            iac.update(torch.tensor([x, 0.5], dtype=torch.float64), out, e)
        models[young] = iac
    zero, halved = models["zero"], models["halved"]
    assert [r.id for r in halved.regions] == [1, 2] and halved.events[0].dim == 0
    assert halved.node(1).errors == (0.9, 0.5) and zero.node(1).learning_progress == 0.0
    assert halved.node(1).learning_progress == pytest.approx(0.9 - 0.7)
    assert halved.node(1).lp_history == (0.0, pytest.approx(0.2))
    assert halved.node(2).learning_progress == pytest.approx(0.0)  # flat errors: no progress either way
    assert "young='halved'" in repr(halved) and "young" not in repr(zero)
    clone = _check_option_state(halved, "young", "zero", ("half", None, 2))
    assert clone.node(1).lp_history == halved.node(1).lp_history


def test_split_on_errors_cuts_where_the_predictions_differ() -> None:
    """``split="errors"``: Γ divides the prediction errors, not the outcomes. Outcomes that vary along dim 1 alike on
    both halves of dim 0, and errors high on the left half only: the paper's Γ cuts dim 1, the errors' cuts dim 0."""
    lo, hi = _box(2)
    rng = torch.Generator().manual_seed(0)
    pts = torch.rand(9, 2, generator=rng, dtype=torch.float64)
    pts[:, 0] = torch.tensor([0.1, 0.9, 0.2, 0.8, 0.3, 0.7, 0.15, 0.85, 0.25], dtype=torch.float64)
    models = {}
    for split in ("outcomes", "errors"):
        iac = IAC(lo, hi, kappa=8, tau=1, theta=1, seed=0, split=split)
        for p in pts:
            out = torch.full((3, 2), 10.0 * float(p[1]), dtype=torch.float64)
            iac.update(p, out, 1.0 if p[0] < 0.5 else 0.01)
        models[split] = iac
    assert models["outcomes"].events[0].dim == 1
    ev = models["errors"].events[0]
    assert ev.dim == 0 and 0.3 < ev.value < 0.7
    assert "split='errors'" in repr(models["errors"]) and "split" not in repr(models["outcomes"])
    _check_option_state(models["errors"], "split", "outcomes", ("error", None, 0))


def test_floor_counts_tiny_and_negative_progress_as_zero() -> None:
    """``floor``: a region whose tiny errors still fall by a little no longer outranks one whose progress is
    negative; both score 0 and a greedy choice draws among their candidates."""
    lo, hi = _box(1)
    models = {}
    for floor in (None, 0.01):
        iac = IAC(lo, hi, kappa=6, tau=1, theta=1, seed=0, histories="own", floor=floor, n_candidates=200)
        # left: errors rise (1.0, 1.1, ...); right: a region already predicted, errors 1e-6 falling slowly
        for k in range(4):
            iac.update(torch.tensor([0.1 + 0.05 * k], dtype=torch.float64), torch.zeros(2, 1, dtype=torch.float64),
                       1.0 + 0.1 * k)
            iac.update(torch.tensor([0.9 - 0.05 * k], dtype=torch.float64), torch.ones(2, 1, dtype=torch.float64),
                       1e-6 * (4 - k))
        models[floor] = iac
    paper, floored = models[None], models[0.01]
    assert [r.id for r in paper.regions] == [1, 2] and paper.events[0].dim == 0
    assert paper.interest(1) == pytest.approx(-0.1) and paper.interest(2) == pytest.approx(1e-6)
    assert floored.interest(1) == 0.0 and floored.interest(2) == 0.0
    assert floored.node(2).learning_progress == pytest.approx(1e-6)  # the history itself is the paper's
    side = {}
    for name, model in models.items():
        greedy = []
        for _ in range(200):
            c = model.sample()
            if not model.last_sample_random:
                greedy.append(float(c[0]) < 0.5)
        side[name] = sum(greedy) / len(greedy)
    assert side[None] == 0.0 and 0.3 < side[0.01] < 0.7  # the paper's goes right only; floored, both
    # A progress above the bar keeps its rank.
    floored.update(torch.tensor([0.05], dtype=torch.float64), torch.zeros(2, 1, dtype=torch.float64), 0.5)
    assert floored.interest(1) == pytest.approx(1.3 - 0.5) and floored.interest(1) > floored.interest(2)
    assert "floor=0.01" in repr(floored) and "floor" not in repr(paper)
    _check_option_state(floored, "floor", None, (-0.1, 1.5, float("nan"), True, "0.1"))


def test_relative_progress_ranks_the_fraction_by_which_errors_fell() -> None:
    """``progress="relative"``: a region whose large errors fell by 0.3 from 1.0 (30 %) no longer outranks one whose
    small errors fell by 0.05 from 0.1 (50 %); the histories stay the paper's, and the floor still applies first."""
    lo, hi = _box(1)
    models = {}
    for progress, floor in (("absolute", None), ("relative", None), ("relative", 0.5)):
        iac = IAC(lo, hi, kappa=6, tau=1, theta=1, seed=0, histories="own", progress=progress, floor=floor,
                  n_candidates=200, epsilon=0.0)
        for k, (big, small) in enumerate(zip((1.0, 1.0, 1.0, 0.7), (0.1, 0.1, 0.1, 0.05))):
            iac.update(torch.tensor([0.1 + 0.05 * k], dtype=torch.float64), torch.zeros(2, 1, dtype=torch.float64), big)
            iac.update(torch.tensor([0.9 - 0.05 * k], dtype=torch.float64), torch.ones(2, 1, dtype=torch.float64),
                       small)
        models[(progress, floor)] = iac
    paper, rel, floored = models[("absolute", None)], models[("relative", None)], models[("relative", 0.5)]
    assert [r.id for r in rel.regions] == [1, 2] and rel.node(1).errors == (1.0, 1.0, 1.0, 0.7)
    assert paper.interest(1) == pytest.approx(0.3) and paper.interest(2) == pytest.approx(0.05)
    assert rel.interest(1) == pytest.approx(0.3) and rel.interest(2) == pytest.approx(0.5)
    assert rel.node(2).learning_progress == pytest.approx(0.05)  # the history itself is the paper's
    assert float(paper.sample()[0]) < 0.5 and float(rel.sample()[0]) > 0.5  # greedy: left, then right
    # the floor reads the fall itself: 0.5 x the mean error (4.05 / 8) is 0.253, above the small region's 0.05 only
    assert floored.interest(1) == pytest.approx(0.3) and floored.interest(2) == 0.0
    # a region whose earlier window is all 0 keeps its progress (at most 0)
    zero = IAC(lo, hi, kappa=6, tau=1, theta=1, seed=0, progress="relative")
    zero.update(torch.tensor([0.5], dtype=torch.float64), torch.zeros(2, 1, dtype=torch.float64), 0.0)
    zero.update(torch.tensor([0.4], dtype=torch.float64), torch.zeros(2, 1, dtype=torch.float64), 0.2)
    assert zero.interest(0) == pytest.approx(-0.2)
    assert "progress='relative'" in repr(rel) and "progress" not in repr(paper)
    _check_option_state(rel, "progress", "absolute", ("fraction", None, 1))


def test_standardized_progress_ranks_the_fall_in_units_of_the_errors_scatter() -> None:
    """``progress="standardized"``: a region whose scattered errors (0.2, 1.4, 0.3, 0.7) fell by 0.3 no longer
    outranks one whose errors (0.10 .. 0.07) fell steadily by 0.02: 0.3 / 0.472 = 0.636 against 0.02 / 0.0112 =
    1.79 (tau = theta = 2: the spread of the last 4 errors, over n)."""
    lo, hi = _box(1)
    models = {}
    for progress in ("absolute", "standardized"):
        iac = IAC(lo, hi, kappa=6, tau=2, theta=2, seed=0, histories="own", progress=progress, floor=0.01,
                  n_candidates=200, epsilon=0.0)
        for k, (noisy, steady) in enumerate(zip((0.2, 1.4, 0.3, 0.7), (0.10, 0.09, 0.08, 0.07))):
            iac.update(torch.tensor([0.1 + 0.05 * k], dtype=torch.float64), torch.zeros(2, 1, dtype=torch.float64),
                       noisy)
            iac.update(torch.tensor([0.9 - 0.05 * k], dtype=torch.float64), torch.ones(2, 1, dtype=torch.float64),
                       steady)
        models[progress] = iac
    paper, std = models["absolute"], models["standardized"]
    assert [r.id for r in std.regions] == [1, 2] and std.node(1).errors == (0.2, 1.4, 0.3, 0.7)
    assert paper.interest(1) == pytest.approx(0.3) and paper.interest(2) == pytest.approx(0.02)
    noisy_spread = math.sqrt(sum((v - 0.65) ** 2 for v in (0.2, 1.4, 0.3, 0.7)) / 4)
    steady_spread = math.sqrt(sum((v - 0.085) ** 2 for v in (0.10, 0.09, 0.08, 0.07)) / 4)
    assert std.interest(1) == pytest.approx(0.3 / noisy_spread) and std.interest(2) == pytest.approx(0.02 / steady_spread)
    assert std.interest(2) > 2 * std.interest(1)
    assert std.node(2).learning_progress == pytest.approx(0.02)  # the history itself is the paper's
    assert float(paper.sample()[0]) < 0.5 and float(std.sample()[0]) > 0.5  # greedy: left, then right
    # errors all equal: no progress, no spread, a score of 0 (not NaN)
    flat = IAC(lo, hi, kappa=6, tau=1, theta=1, seed=0, progress="standardized")
    for _ in range(3):
        flat.update(torch.tensor([0.5], dtype=torch.float64), torch.zeros(2, 1, dtype=torch.float64), 0.25)
    assert flat.interest(0) == 0.0
    assert "progress='standardized'" in repr(std) and "progress" not in repr(paper)
    _check_option_state(std, "progress", "absolute", ("z-score", None, 2))


def _check_option_state(model: IAC, name: str, default: object, bad: tuple) -> IAC:
    """Option ``name`` of ``model`` survives a state round trip, a state written before the option reads
    ``default``, and each of ``bad`` is refused by name. Returns the restored clone (before the old state)."""
    value, o = getattr(model.options, name), model.options
    state = model.state_dict()
    assert state["options"][name] == value
    clone = IAC(model.low, model.high, kappa=o.kappa, tau=o.tau, theta=o.theta, seed=1)
    clone.load_state_dict(state)
    assert getattr(clone.options, name) == value
    old = IAC(model.low, model.high, kappa=o.kappa, tau=o.tau, theta=o.theta, seed=1)
    del state["options"][name]  # a state written before the option
    old.load_state_dict(state)
    assert getattr(old.options, name) == default
    for b in bad:
        _raises(name, IAC, model.low, model.high, kappa=4, tau=1, theta=1, **{name: b})
    return clone
