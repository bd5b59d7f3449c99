"""Tests of the rival interest models (curio.intrinsic._interest) against IAC."""

from __future__ import annotations

import functools
import io

import pytest
import torch

from _compare import same_state

from curio.intrinsic import (
    IAC,
    RIAC,
    ErrorMaxInterest,
    InterestModel,
    OracleInterest,
    UniformInterest,
    interest_from_spec,
    learning_progress,
    windows_from_kappa,
)

LOW, HIGH = torch.zeros(2, dtype=torch.float64), torch.ones(2, dtype=torch.float64)
KAPPA = 20
TAU, THETA = windows_from_kappa(KAPPA)


def _sector(c: torch.Tensor) -> int:
    """0: unlearnable (x < 1/3), 1: learnable, 2: trivial (x >= 2/3)."""
    x = float(c[0])
    return 0 if x < 1 / 3 else (1 if x < 2 / 3 else 2)


class _World:
    """A synthetic 2-D command space with an unlearnable, a learnable and a trivial third.

    Unlearnable: random outcomes and a constant high, noisy error. Learnable:
    outcomes a smooth function of the command, error falling with the number
    of samples taken there. Trivial: zero outcomes and a constant error ~0.
    """

    def __init__(self, seed: int) -> None:
        self.gen = torch.Generator().manual_seed(1000 + seed)
        self.n_learn = 0

    def __call__(self, c: torch.Tensor) -> tuple[torch.Tensor, float]:
        s = _sector(c)
        if s == 0:
            return torch.randn(4, 2, generator=self.gen, dtype=torch.float64), 0.5 + 0.05 * float(
                torch.randn((), generator=self.gen)
            )
        if s == 1:
            err = 0.5 / (1 + self.n_learn / 20)
            self.n_learn += 1
            return 0.3 * torch.stack([c.sin(), c.cos()]).T.repeat(2, 1), err
        return torch.zeros(4, 2, dtype=torch.float64), 0.001


def _make(name: str, seed: int) -> IAC:
    cls = interest_from_spec({"uniform_flat": "uniform", "uniform": "uniform(partition=iac)"}.get(name, name))
    return cls(LOW, HIGH, kappa=KAPPA, tau=TAU, theta=THETA, seed=seed)


def _shares(name: str, seeds: range, n: int = 450, warmup: int = 100) -> list[float]:
    """Share of the samples after the warm-up in each sector, pooled over seeds."""
    counts = torch.zeros(3)
    for seed in seeds:
        model, world = _make(name, seed), _World(seed)
        for i in range(n):
            c = model.sample()
            outcome, err = world(c)
            model.update(c, outcome, err)
            if i >= warmup:
                counts[_sector(c)] += 1
    return (counts / counts.sum()).tolist()


def test_learning_progress_models_avoid_the_unlearnable_third_error_max_seeks_it() -> None:
    seeds = range(3)
    uniform = _shares("uniform", seeds)
    iac, riac, error_max = (_shares(m, seeds) for m in ("iac", "riac", "error_max"))
    # Uniform choice: about a third everywhere.
    assert all(abs(s - 1 / 3) < 0.06 for s in uniform), uniform
    # IAC: under half uniform's share in the unlearnable part, most samples in the learnable one.
    assert iac[0] < 0.5 * uniform[0], (iac, uniform)
    assert iac[1] > 0.5, iac
    # R-IAC-style: clearly less than uniform (measured 0.23 vs 0.35 here; its |progress| is
    # drawn by the noise of the unlearnable errors, so less than IAC's avoidance).
    assert riac[0] < 0.8 * uniform[0], (riac, uniform)
    assert riac[1] > uniform[1], (riac, uniform)
    # Error maximisation: goes to the unlearnable part.
    assert error_max[0] > 0.65, error_max


def test_uniform_with_partition_draws_like_iac_with_epsilon_one() -> None:
    uni = UniformInterest(LOW, HIGH, kappa=5, tau=2, theta=3, seed=3)
    iac = IAC(LOW, HIGH, kappa=5, tau=2, theta=3, epsilon=1.0, seed=3)
    world_a, world_b = _World(0), _World(0)
    for _ in range(40):
        a, b = uni.sample(), iac.sample()
        assert torch.equal(a, b) and uni.last_sample_random
        assert uni.update(a, *world_a(a)) == iac.update(b, *world_b(b))
    assert [r.id for r in uni.regions] == [r.id for r in iac.regions] and len(uni.regions) > 2


def test_uniform_with_the_errors_partition_grows_it_like_iac_split_errors() -> None:
    """``UniformInterest(split="errors")``: the same draws, and the tree of ``IAC(split="errors", epsilon=1)``, which
    is not the tree of Γ on the outcomes."""
    uni = UniformInterest(LOW, HIGH, kappa=5, tau=2, theta=3, seed=3, split="errors")
    iac = IAC(LOW, HIGH, kappa=5, tau=2, theta=3, epsilon=1.0, seed=3, split="errors")
    paper = UniformInterest(LOW, HIGH, kappa=5, tau=2, theta=3, seed=3)
    worlds = [_World(0), _World(0), _World(0)]
    for _ in range(40):
        a, b, c = uni.sample(), iac.sample(), paper.sample()
        assert torch.equal(a, b) and torch.equal(a, c)
        assert uni.update(a, *worlds[0](a)) == iac.update(b, *worlds[1](b))
        paper.update(c, *worlds[2](c))
    cuts = [(e.dim, e.value) for e in uni.events]
    assert cuts == [(e.dim, e.value) for e in iac.events] and cuts != [(e.dim, e.value) for e in paper.events]
    assert uni.options.split == "errors" and "split='errors'" in repr(uni)
    again = UniformInterest(LOW, HIGH, kappa=5, seed=0)
    again.load_state_dict(uni.state_dict())
    assert again.options.split == "errors" and again.options.epsilon == 1.0


def test_uniform_without_partition_keeps_one_region() -> None:
    flat = _make("uniform_flat", 0)
    world = _World(0)
    for _ in range(60):
        c = flat.sample()
        assert flat.update(c, *world(c)) == 0
    assert [r.id for r in flat.regions] == [0] and flat.events == []


def _brute_force_riac_cut(xs: list[float], errors: list[float], tau: int, theta: int) -> tuple[float, float]:
    """(value, Q) of the 1-D cut maximising n1 * n2 * |I(left) - I(right)|, by exhaustive search."""
    best = (float("nan"), -1.0)
    vals = sorted(set(xs))
    for lo, hi in zip(vals[:-1], vals[1:]):
        v = (lo + hi) / 2
        left = [e for x, e in zip(xs, errors) if x < v]
        right = [e for x, e in zip(xs, errors) if x >= v]
        q = len(left) * len(right) * abs(abs(learning_progress(left, tau, theta)) - abs(learning_progress(right, tau, theta)))
        if q > best[1] + 1e-12:
            best = (v, q)
    return best


def test_riac_splits_where_progress_differs_and_rebuilds_histories() -> None:
    model = RIAC(torch.zeros(1, dtype=torch.float64), torch.ones(1, dtype=torch.float64), kappa=9, tau=2, theta=3, seed=0)
    xs = [0.05, 0.85, 0.15, 0.95, 0.25, 0.75, 0.35, 0.65, 0.45, 0.55]
    errors = [1.0 / (i + 1) if x < 0.5 else 0.7 for i, x in enumerate(xs)]  # left learns, right is flat
    for x, err in zip(xs, errors):
        model.update(torch.tensor([x], dtype=torch.float64), torch.tensor([[x]]), err)
    (event,) = model.events
    value, q = _brute_force_riac_cut(xs, errors, 2, 3)
    assert q > 0 and event.dim == 0 and event.value == pytest.approx(value)
    left, right = model.node(event.left), model.node(event.right)
    # Own samples' errors, in time order (not the parent's, as IAC would inherit).
    assert list(left.errors) == [e for x, e in zip(xs, errors) if x < value]
    assert list(right.errors) == [e for x, e in zip(xs, errors) if x >= value]
    for node in (left, right):
        assert list(node.lp_history) == pytest.approx(
            [learning_progress(list(node.errors[: k + 1]), 2, 3) for k in range(len(node.errors))]
        )
        assert model.interest(node.id) == pytest.approx(abs(learning_progress(list(node.errors), 2, 3)))
    assert model.interest(0) < 0  # an inner node is never chosen


def test_riac_cut_ties_go_to_the_balanced_cut() -> None:
    model = RIAC(torch.zeros(1, dtype=torch.float64), torch.ones(1, dtype=torch.float64), kappa=5, tau=1, theta=1, seed=0)
    for x in (0.1, 0.2, 0.3, 0.4, 0.5, 0.6):  # flat errors everywhere: every Q is 0
        model.update(torch.tensor([x], dtype=torch.float64), torch.tensor([[x]]), 0.5)
    assert model.events[0].value == pytest.approx(0.35)


def test_riac_proportional_choice_matches_interests() -> None:
    model = RIAC(torch.zeros(1), torch.ones(1), kappa=9, tau=1, theta=1, epsilon=0.0, seed=0)
    # Left: progress 0.3 at the end, right: progress 0.1.
    for x, e in [(0.1, 1.0), (0.9, 1.0), (0.2, 0.9), (0.8, 0.95), (0.3, 0.8), (0.7, 0.9),
                 (0.35, 0.7), (0.65, 0.85), (0.4, 0.6), (0.6, 0.75)]:
        model.update(torch.tensor([x]), torch.tensor([[x]]), e)
    a, b = (r.id for r in model.regions)
    ia, ib = model.interest(a), model.interest(b)
    assert ia > 0 and ib > 0
    n = 2000
    left = sum(model.region_of(model.sample()) == a for _ in range(n)) / n
    expected = ia / (ia + ib)
    assert abs(left - expected) < 4 * (expected * (1 - expected) / n) ** 0.5 + 1e-9, (left, expected)


def test_riac_signed_progress_clips_a_rising_error_to_zero_interest() -> None:
    box = (torch.zeros(1, dtype=torch.float64), torch.ones(1, dtype=torch.float64))
    models = {}
    for absolute in (True, False):
        model = RIAC(*box, kappa=3, tau=1, theta=1, epsilon=0.0, n_candidates=50, seed=0, absolute=absolute)
        # left of 0.5 the error falls (1.0 -> 0.5: progress 0.5), right of it it rises (0.2 -> 0.6: progress -0.4)
        for x, e in ((0.1, 1.0), (0.9, 0.2), (0.2, 0.5), (0.8, 0.6)):
            model.update(torch.tensor([x], dtype=torch.float64), torch.tensor([[x]], dtype=torch.float64), e)
        (event,) = model.events
        assert event.value == pytest.approx(0.5)
        assert model.node(event.left).errors == (1.0, 0.5) and model.node(event.right).errors == (0.2, 0.6)
        models[absolute] = (model, event.left, event.right)
    model, left, right = models[True]
    assert (model.interest(left), model.interest(right)) == pytest.approx((0.5, 0.4))
    n = 400
    share = sum(model.region_of(model.sample()) == left for _ in range(n)) / n
    expected = 0.5 / 0.9
    assert abs(share - expected) < 4 * (expected * (1 - expected) / n) ** 0.5, share
    model, left, right = models[False]
    assert model.interest(left) == pytest.approx(0.5) and model.interest(right) == 0.0  # max(-0.4, 0)
    assert all(model.region_of(model.sample()) == left for _ in range(50))  # a region of interest 0 is never chosen
    clone = RIAC(*box, kappa=3, tau=1, theta=1, seed=1)  # absolute=True until the state says otherwise
    clone.load_state_dict(model.state_dict())
    assert not clone.absolute and clone.interest(right) == 0.0 and repr(clone) == repr(model)


def test_error_max_picks_highest_recent_mean_error() -> None:
    model = ErrorMaxInterest(torch.zeros(1), torch.ones(1), kappa=4, tau=1, theta=2, epsilon=0.0, seed=0)
    for x, e in [(0.1, 0.2), (0.2, 0.2), (0.3, 0.2), (0.7, 0.9), (0.8, 0.1)]:
        model.update(torch.tensor([x]), torch.tensor([[x]] * 2), e)
    a, b = (r.id for r in model.regions)
    # IAC's mechanics: both children inherit the parent's errors [.2, .2, .2, .9]; b then gets 0.1.
    assert model.interest(a) == pytest.approx(0.55)  # mean of the last theta=2 errors: .2, .9
    assert model.interest(b) == pytest.approx(0.5)  # .9, .1
    assert all(model.region_of(model.sample()) == a for _ in range(20))
    model.update(torch.tensor([0.15]), torch.tensor([[0.15]] * 2), 0.0)  # a's recent error falls
    assert model.interest(a) == pytest.approx(0.45)
    assert all(model.region_of(model.sample()) == b for _ in range(20))


@pytest.mark.parametrize("name", ["iac", "riac", "error_max", "uniform", "uniform_flat"])
def test_state_dict_round_trip_gives_identical_next_samples(name: str) -> None:
    model, world = _make(name, 5), _World(5)
    for _ in range(70):
        c = model.sample()
        model.update(c, *world(c))
    buf = io.BytesIO()
    torch.save(model.state_dict(), buf)
    buf.seek(0)
    state = torch.load(buf, weights_only=True)
    clone = _make(name, 99)
    clone.load_state_dict(state)
    assert repr(clone) == repr(model)
    world_b = _World(5)
    world_b.gen.set_state(world.gen.get_state())
    world_b.n_learn = world.n_learn
    for _ in range(30):
        a, b = model.sample(), clone.sample()
        assert torch.equal(a, b)
        assert model.update(a, *world(a)) == clone.update(b, *world_b(b))
    assert [r.id for r in model.regions] == [r.id for r in clone.regions]


def test_states_of_other_models_are_refused() -> None:
    models = {name: _make(name, 0) for name in ("iac", "riac", "error_max", "uniform")}
    for name, model in models.items():
        for other, src in models.items():
            if other != name:
                with pytest.raises(ValueError, match="state"):
                    model.load_state_dict(src.state_dict())


def test_same_seed_same_commands_and_all_are_interest_models() -> None:
    for name in ("riac", "error_max", "uniform"):
        runs = []
        for _ in range(2):
            model, world = _make(name, 11), _World(11)
            cs = []
            for _ in range(40):
                c = model.sample()
                model.update(c, *world(c))
                cs.append(c)
            runs.append(torch.stack(cs))
        assert isinstance(model, InterestModel)
        assert torch.equal(runs[0], runs[1])


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda: RIAC(LOW, HIGH, kappa=4, tau=1, theta=1, absolute=1), "absolute"),
        (lambda: RIAC(LOW, HIGH, kappa=1, tau=1, theta=1), "kappa"),
        (lambda: RIAC(LOW, HIGH, kappa=4, tau=0, theta=1), "tau"),
        (lambda: ErrorMaxInterest(LOW, HIGH, kappa=4, tau=1, theta=1, epsilon=2.0), "epsilon"),
        (lambda: ErrorMaxInterest(LOW, torch.zeros(2), kappa=4, tau=1, theta=1), "low must be < high"),
        (lambda: UniformInterest(LOW, HIGH, partition="yes"), "partition"),
        (lambda: UniformInterest(LOW, HIGH), "kappa"),
        (lambda: UniformInterest(LOW, HIGH, kappa=4, seed=1.5), "seed"),
        (lambda: UniformInterest(LOW, HIGH, kappa=4, split="outcome"), "split"),
        (lambda: ErrorMaxInterest(LOW, HIGH, kappa=4, tau=1, theta=1, floor=0.01), "floor must be None"),
        (lambda: ErrorMaxInterest(LOW, HIGH, kappa=4, tau=1, theta=1, progress="relative"),
         "progress must be 'absolute'"),
        (lambda: ErrorMaxInterest(LOW, HIGH, kappa=4, tau=1, theta=1, progress="standardized"),
         "progress must be 'absolute'"),
    ],
)
def test_bad_arguments_raise_naming_them(build, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        build()


@pytest.mark.parametrize("name", ["riac", "error_max", "uniform"])
def test_bad_updates_raise_naming_the_argument(name: str) -> None:
    model = _make(name, 0)
    c = model.sample()
    with pytest.raises(ValueError, match="command"):
        model.update(torch.tensor([2.0, 0.0], dtype=torch.float64), torch.zeros(3, 2), 0.1)
    with pytest.raises(ValueError, match="outcome"):
        model.update(c, torch.tensor([[float("nan"), 0.0]]), 0.1)
    with pytest.raises(ValueError, match="error"):
        model.update(c, torch.zeros(3, 2), float("inf"))
    with pytest.raises(ValueError, match="state"):
        model.load_state_dict({"kind": model.state_dict()["kind"], "version": 1})



def test_a_region_learner_restores_its_rival_interest_models_state_and_refuses_anothers():
    """RegionLearner.load_state_dict checks the state with a model of its own interest class (not always IAC)."""
    from curio.envs import collect_pushes
    from curio.envs import PushCommandSpace
    from curio.intrinsic import LearnerOptions, RegionLearner
    from curio.world_models import LSTMWorldModel

    pushes = collect_pushes([2, 17, 5, 11, 8], [90.0, 70.0, 80.0, 100.0, 110.0], num_workers=1, progress=False)
    model = LSTMWorldModel(generator=torch.Generator().manual_seed(0))
    model.fit_normalization(pushes)
    opts = LearnerOptions(kappa=3, updates_per_push=1, batch_size=2, n_candidates=10)
    for factory in (RIAC, ErrorMaxInterest, functools.partial(UniformInterest, partition=False)):
        learner = RegionLearner(model, PushCommandSpace(), opts, seed=1, interest=factory)
        for push in pushes:  # each command drawn (the interest model's generator moves), then a push observed
            learner.next_command()
            learner.pending = learner.space.from_motor_command(push["next", "motor_command"][0])
            learner.observe(push)
        flat = isinstance(learner.iac, UniformInterest)  # partition=False: one region; the others split at kappa 3
        assert learner.iac.n_samples == 5 and len(learner.iac.regions) == (1 if flat else 2)
        state = learner.state_dict()
        again = RegionLearner(model, PushCommandSpace(), opts, seed=7, interest=factory)  # another seed: nothing shared
        unrestored = again.iac.state_dict()
        again.load_state_dict(state)
        assert type(again.iac) is type(learner.iac)
        assert same_state(again.iac.state_dict(), learner.iac.state_dict())
        assert not same_state(unrestored, learner.iac.state_dict())
        assert again.history == learner.history and sorted(again.models) == sorted(learner.models)
        for _ in range(5):  # the next choices are the saved learner's, not those of seed 7
            assert torch.equal(again.iac.sample(), learner.iac.sample())
        with pytest.raises(ValueError, match="state dict of IAC"):
            RegionLearner(model, PushCommandSpace(), opts, seed=1).load_state_dict(state)



def _learnable_third(commands: torch.Tensor) -> torch.Tensor:
    """The oracle's knowledge of _World: its learnable third (1/3 <= x < 2/3)."""
    return (commands[:, 0] >= 1 / 3) & (commands[:, 0] < 2 / 3)


def test_the_oracle_sends_its_greedy_choices_to_what_it_is_told_and_partitions_like_iac() -> None:
    oracle = OracleInterest(LOW, HIGH, kappa=KAPPA, tau=TAU, theta=THETA, seed=5, worth=_learnable_third)
    twin = IAC(LOW, HIGH, kappa=KAPPA, tau=TAU, theta=THETA, seed=5)
    world, randoms, greedy_in = _World(5), 0, []
    for _ in range(400):
        c = oracle.sample()
        outcome, err = world(c)
        if oracle.last_sample_random:
            randoms += 1
        else:
            greedy_in.append(_sector(c) == 1)
        oracle.update(c, outcome, err)
        twin.update(c, outcome, err)  # the same samples: the same tree
    assert all(greedy_in) and len(greedy_in) == 400 - randoms
    assert 0.22 < randoms / 400 < 0.38  # epsilon 0.3 (binomial sd 0.023)
    assert [(r.id, r.cuts, r.n_samples) for r in oracle.regions] == [(r.id, r.cuts, r.n_samples) for r in twin.regions]
    assert [(e.parent, e.dim, e.value) for e in oracle.events] == [(e.parent, e.dim, e.value) for e in twin.events]


def test_the_oracle_continues_identically_after_a_state_round_trip_and_refuses_other_states() -> None:
    a = OracleInterest(LOW, HIGH, kappa=4, tau=1, theta=2, seed=3, worth=_learnable_third)
    for _ in range(9):
        c = a.sample()
        a.update(c, c.repeat(2, 1), float(c[0]))
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    buf.seek(0)
    b = OracleInterest(LOW, HIGH, kappa=4, tau=1, theta=2, seed=99, worth=_learnable_third)
    b.load_state_dict(torch.load(buf, weights_only=True))
    assert same_state(a.state_dict(), b.state_dict())
    assert [a.sample().tolist() for _ in range(10)] == [b.sample().tolist() for _ in range(10)]
    with pytest.raises(ValueError, match="state dict of OracleInterest .*kind 'oracle'.*got kind 'iac'"):
        b.load_state_dict(IAC(LOW, HIGH, kappa=4, tau=1, theta=2, seed=0).state_dict())
    with pytest.raises(ValueError, match="state must be a state dict of IAC, got one of kind 'oracle'"):
        IAC(LOW, HIGH, kappa=4, tau=1, theta=2, seed=0).load_state_dict(a.state_dict())


@pytest.mark.parametrize(("worth", "match"), [
    (None, "worth must be a callable .* got NoneType"),
    ("x > 0.5", "worth must be a callable .* got str"),
])
def test_an_oracle_without_a_callable_worth_is_refused(worth, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        OracleInterest(LOW, HIGH, kappa=4, tau=1, theta=2, seed=0, worth=worth)


@pytest.mark.parametrize(("worth", "match"), [
    (lambda c: (c[:, 0] > 0.5).float(), r"worth must return a bool tensor \[1000\] .*got torch.float32 tensor of shape \(1000,\)"),
    (lambda c: c[:, :1] > 0.5, r"worth must return a bool tensor \[1000\] .*shape \(1000, 1\)"),
    (lambda c: [True] * len(c), r"worth must return a bool tensor \[1000\] .*got list"),
    (lambda c: c[:, 0] > 2.0, "worth marks none of the 1000 candidates"),
])
def test_a_malformed_or_empty_worth_is_refused_when_it_is_asked(worth, match: str) -> None:
    oracle = OracleInterest(LOW, HIGH, kappa=4, tau=1, theta=2, epsilon=0.0, seed=0, worth=worth)
    with pytest.raises(ValueError, match=match):
        oracle.sample()
    assert oracle.n_samples == 0 and oracle.last_sample_random is None  # nothing was chosen


def test_an_error_max_state_with_a_floor_is_refused() -> None:
    """A floor ranks learning progress; an ErrorMaxInterest state that holds one is refused, not silently kept."""
    model = ErrorMaxInterest(LOW, HIGH, kappa=4, tau=1, theta=1, seed=0)
    state = model.state_dict()
    state["options"]["floor"] = 0.01
    with pytest.raises(ValueError, match="floor must be None"):
        ErrorMaxInterest(LOW, HIGH, kappa=4, tau=1, theta=1, seed=1).load_state_dict(state)
    state = model.state_dict()
    state["options"]["progress"] = "relative"
    with pytest.raises(ValueError, match="progress must be 'absolute'"):
        ErrorMaxInterest(LOW, HIGH, kappa=4, tau=1, theta=1, seed=1).load_state_dict(state)
    split = ErrorMaxInterest(LOW, HIGH, kappa=4, tau=1, theta=1, seed=0, split="errors")  # a partition option is its
    assert split.options.split == "errors"
