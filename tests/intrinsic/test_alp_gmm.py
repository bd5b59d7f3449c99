"""ALP-GMM: absolute learning progress per push, a Gaussian mixture over (command, ALP), its state and its seeds."""

from __future__ import annotations

import io

import pytest
import torch

pytest.importorskip("sklearn")

from curio.intrinsic import AlpGmm, AlpGmmOptions, Chooser, RegionTree, _alp_gmm, canonical_spec, interest_from_spec

LOW, HIGH = torch.zeros(2), torch.ones(2)
OPTIONS = AlpGmmOptions(warmup=10, fit_every=10, random=0.2, n_candidates=200)


def _error(c: torch.Tensor, i: int) -> float:
    """The left half (c[0] < 0.5) is learnt: its error falls by 0.05 a push there; the right half's stays 1."""
    return max(0.0, 2.0 - 0.05 * i) if float(c[0]) < 0.5 else 1.0


def _drive(teacher: AlpGmm, n: int, start: int = 0) -> list[torch.Tensor]:
    out = []
    for i in range(start, start + n):
        c = teacher.sample()
        teacher.update(c, c.view(1, -1), _error(c, i))
        out.append(c)
    return out


def test_the_alp_of_a_push_is_its_errors_distance_to_the_nearest_earlier_commands() -> None:
    teacher = AlpGmm(LOW, HIGH, OPTIONS, seed=0)
    assert teacher.update(torch.tensor([0.1, 0.1]), torch.zeros(1, 2), 2.0) == 0.0
    assert teacher.update(torch.tensor([0.9, 0.9]), torch.zeros(1, 2), 0.5) == pytest.approx(1.5)
    # nearest earlier command: (0.9, 0.9), error 0.5
    assert teacher.update(torch.tensor([0.8, 0.7]), torch.zeros(1, 2), 0.75) == pytest.approx(0.25)
    assert teacher.alps == pytest.approx([0.0, 1.5, 0.25]) and isinstance(teacher, Chooser)


def test_after_its_fits_the_greedy_pushes_go_where_the_error_changes() -> None:
    teacher = AlpGmm(LOW, HIGH, OPTIONS, seed=1)
    _drive(teacher, 40)
    assert teacher.n_fits == 4
    greedy = []
    for i in range(40, 100):
        c = teacher.sample()
        if not teacher.last_sample_random:
            greedy.append(float(c[0]) < 0.5)
        teacher.update(c, c.view(1, -1), _error(c, i))
    assert len(greedy) > 30 and sum(greedy) / len(greedy) > 0.8


def test_its_draws_come_from_its_seed_alone_and_a_state_round_trip_continues_exactly() -> None:
    torch.manual_seed(0)
    a = AlpGmm(LOW, HIGH, OPTIONS, seed=7)
    first = _drive(a, 35)
    torch.manual_seed(123)  # the global generators play no part
    b = AlpGmm(LOW, HIGH, OPTIONS, seed=7)
    assert all(torch.equal(x, y) for x, y in zip(first, _drive(b, 35)))
    assert not all(torch.equal(x, y) for x, y in zip(first, _drive(AlpGmm(LOW, HIGH, OPTIONS, seed=8), 35)))
    buffer = io.BytesIO()
    torch.save(a.state_dict(), buffer)
    buffer.seek(0)
    restored = AlpGmm(LOW, HIGH, OPTIONS, seed=7)
    restored.load_state_dict(torch.load(buffer, weights_only=True))
    assert all(torch.equal(x, y) for x, y in zip(_drive(a, 25, 35), _drive(restored, 25, 35)))
    assert a.state_dict()["alps"] == restored.state_dict()["alps"] and a.n_fits == restored.n_fits == 6


@pytest.mark.parametrize("other, match", [
    (lambda: AlpGmm(LOW, HIGH, AlpGmmOptions(warmup=12), seed=7), "other options or seed"),
    (lambda: AlpGmm(LOW, HIGH, OPTIONS, seed=8), "other options or seed"),
    (lambda: AlpGmm(LOW, 2 * HIGH, OPTIONS, seed=7), "another box"),
])
def test_a_state_of_another_configuration_is_refused_and_changes_nothing(other, match: str) -> None:
    source = AlpGmm(LOW, HIGH, OPTIONS, seed=7)
    _drive(source, 12)
    target = other()
    before = target.state_dict()
    with pytest.raises(ValueError, match=match):
        target.load_state_dict(source.state_dict())
    assert target.state_dict()["commands"] == before["commands"] and target.n_fits == 0
    with pytest.raises(ValueError, match="must be an AlpGmm state_dict"):
        target.load_state_dict(RegionTree(LOW, HIGH).state_dict())


def test_bad_settings_are_refused_by_name() -> None:
    with pytest.raises(ValueError, match="AlpGmmOptions.random must be a number in"):
        AlpGmmOptions(random=1.5)
    with pytest.raises(ValueError, match="AlpGmmOptions.warmup must be an int >= 2"):
        AlpGmmOptions(warmup=1)
    with pytest.raises(ValueError, match="low and high must be finite 1-D tensors"):
        AlpGmm(HIGH, LOW)
    with pytest.raises(ValueError, match="alp_gmm: window must be a whole number of pushes"):
        interest_from_spec("alp_gmm(window=2.5)")


def test_without_scikit_learn_it_names_the_extra(monkeypatch) -> None:
    monkeypatch.setattr(_alp_gmm.importlib.util, "find_spec", lambda name: None)
    with pytest.raises(ValueError, match=r"pip install 'curio\[alp\]'"):
        AlpGmm(LOW, HIGH)


def test_the_registry_builds_it_with_the_partition_its_spec_names() -> None:
    assert canonical_spec("alp_gmm(random=0.2, fit_every=20, partition=iac)") == "alp_gmm"
    factory = interest_from_spec("alp_gmm(random=0.1, window=50, partition=errors)")
    teacher = factory(LOW, HIGH, kappa=5, tau=2, theta=3, epsilon=0.3, n_candidates=100, seed=3, candidate_sampler=None)
    assert isinstance(teacher, AlpGmm) and teacher.options.random == 0.1 and teacher.options.window == 50
    tree = teacher.partition(LOW, HIGH, kappa=5, tau=2, theta=3)
    assert isinstance(tree, RegionTree) and tree.options.split == "errors" and tree.options.kappa == 5
    one = interest_from_spec("alp_gmm(partition=none)")(LOW, HIGH, kappa=5, seed=0).partition(LOW, HIGH, kappa=5)
    assert one.n_nodes == 1 and one.options.kappa > 10**9
