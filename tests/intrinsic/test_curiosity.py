"""The active loop: region learner, collector policy, ensemble, checkpoints and resume."""

from __future__ import annotations

import copy
import dataclasses

import pytest
import torch
from torchrl.collectors import Collector

from curio.envs import EPISODE_STEPS, PushCommandSpace, collect_pushes, make_push_env
from curio.experiments import CuriosityConfig, run_loop
from curio.intrinsic import (
    CuriosityPolicy,
    LearnerOptions,
    RegionEnsemble,
    RegionLearner,
)
from curio.world_models import LSTMWorldModel, sequence_errors


@pytest.fixture(scope="module")
def model():
    pushes = collect_pushes([2, 17, 11, 5], [90.0, 90.0, 70.0, 100.0], num_workers=1, progress=False)
    m = LSTMWorldModel(generator=torch.Generator().manual_seed(0))
    m.fit_normalization(pushes)
    return m


def _run(learner: RegionLearner, n: int) -> list:
    env = make_push_env()
    collector = Collector(env, CuriosityPolicy(learner), frames_per_batch=EPISODE_STEPS, total_frames=EPISODE_STEPS * n)
    pushes = []
    try:
        for batch in collector:
            push = batch.reshape(-1).exclude("collector")
            learner.observe(push)
            pushes.append(push)
    finally:
        collector.shutdown()
    return pushes


def test_command_space_round_trip_and_sampler():
    space = PushCommandSpace()
    for position in (1, 9, 10, 18):
        assert space.decode(space.encode(position, 73.0)) == (position, 73.0)
    cands = space.sampler(500, torch.Generator().manual_seed(0))
    assert ((cands >= space.low) & (cands <= space.high)).all()
    assert {space.decode(c)[0] for c in cands} == set(range(1, 19))
    with pytest.raises(ValueError, match="position"):
        space.encode(19, 90.0)
    with pytest.raises(ValueError, match="motor_command"):
        space.from_motor_command(torch.zeros(3))


def test_pushes_reach_their_regions_buffer_and_splits_divide_it(model):
    learner = RegionLearner(model, PushCommandSpace(), LearnerOptions(kappa=3, updates_per_push=1, batch_size=2), seed=0)
    pushes = _run(learner, 10)
    assert len(learner.iac.events) >= 2
    assert sorted(learner.models) == sorted(r.id for r in learner.iac.regions)
    total = 0
    for region in learner.iac.regions:
        buffer = learner.buffers[region.id]
        assert len(buffer) == region.n_samples
        total += len(buffer)
        if len(buffer):
            stored = buffer.storage[torch.arange(len(buffer))]
            commands = learner.space.from_motor_command(stored["next", "motor_command"][:, 0])
            assert learner.iac.regions_of(commands).tolist() == [region.id] * len(buffer)
    assert total == len(pushes) == 10
    # Each push was made with a command the learner drew: theta in whole degrees, as its sampler draws.
    assert all(abs(h["theta_deg"] - round(h["theta_deg"])) < 1e-3 for h in learner.history)


def test_children_inherit_weights_optimiser_and_histories(model):
    learner = RegionLearner(model, PushCommandSpace(), LearnerOptions(kappa=3, updates_per_push=1, batch_size=2), seed=1)
    env = make_push_env()
    policy = CuriosityPolicy(learner)
    for _ in range(12):
        parent = {k: {n: v.clone() for n, v in m.state_dict().items()} for k, m in learner.models.items()}
        parent_opt = {k: copy.deepcopy(o.state_dict()["state"]) for k, o in learner.optimizers.items()}
        errors = {r.id: list(r.errors) for r in learner.iac.regions}
        n_events = len(learner.iac.events)
        push = env.rollout(EPISODE_STEPS, policy)
        result = learner.observe(push)
        if len(learner.iac.events) > n_events:
            event = learner.iac.events[-1]
            other = event.right if result["region"] == event.left else event.left
            for name, value in learner.models[other].state_dict().items():
                assert torch.equal(value, parent[event.parent][name]), name
            assert list(learner.iac.node(other).errors) == errors[event.parent]
            assert list(learner.iac.node(result["region"]).errors) == errors[event.parent] + [pytest.approx(result["error"])]
            assert event.parent not in learner.models
            other_state = learner.optimizers[other].state_dict()["state"]
            assert other_state.keys() == parent_opt[event.parent].keys()
            for i, st in other_state.items():
                for name, value in st.items():
                    assert torch.equal(torch.as_tensor(value), torch.as_tensor(parent_opt[event.parent][i][name]))
            break
    else:
        pytest.fail("no split in 12 pushes with kappa=3")


def test_error_is_recorded_before_or_after_the_update(model):
    push = collect_pushes([17], [90.0], num_workers=1, progress=False)[0]
    errors = {}
    for timing in ("before", "after"):
        learner = RegionLearner(model, PushCommandSpace(), LearnerOptions(updates_per_push=20, batch_size=1, error_timing=timing), seed=0)
        learner.next_command()
        learner.pending = learner.space.from_motor_command(push["next", "motor_command"][0])
        errors[timing] = learner.observe(push)["error"]
    untrained = float(sequence_errors(model, push.unsqueeze(0))[0])
    assert errors["before"] == pytest.approx(untrained, rel=1e-5)
    assert errors["after"] < 0.5 * errors["before"]


def test_a_pushed_command_that_is_not_the_pending_one_is_refused(model):
    learner = RegionLearner(model, PushCommandSpace(), seed=0)
    learner.next_command()
    learner.pending = learner.space.encode(1, 60.0)
    push = collect_pushes([18], [119.0], num_workers=1, progress=False)[0]
    with pytest.raises(ValueError, match="pending command"):
        learner.observe(push)


def test_ensemble_routes_each_sequence_to_its_region_model(model):
    learner = RegionLearner(model, PushCommandSpace(), LearnerOptions(kappa=3, updates_per_push=2, batch_size=2), seed=2)
    pushes = torch.stack(_run(learner, 8))
    ensemble = learner.ensemble()
    assert isinstance(ensemble, RegionEnsemble) and len(ensemble.members) == len(learner.models)
    regions = ensemble.regions_of(pushes)
    expected = torch.stack([sequence_errors(learner.models[int(r)], pushes[i : i + 1])[0] for i, r in enumerate(regions)])
    assert torch.allclose(ensemble.sequence_errors(pushes), expected, rtol=1e-5, atol=1e-7)
    forecast = ensemble.open_loop_forecast(pushes)
    assert forecast.shape == (8, EPISODE_STEPS, 6)
    out = ensemble(pushes.clone())
    assert out["next", "polyflap_pose_pred"].shape == (8, EPISODE_STEPS, 6)
    stats = ensemble.evaluate(pushes)
    assert stats["avg_sse"] == pytest.approx(float(expected.mean()), rel=1e-5)


def test_learner_state_dict_round_trip_continues_identically(model):
    a = RegionLearner(model, PushCommandSpace(), LearnerOptions(kappa=3, updates_per_push=1, batch_size=2), seed=3)
    _run(a, 5)
    b = RegionLearner(model, PushCommandSpace(), LearnerOptions(kappa=3, updates_per_push=1, batch_size=2), seed=99)
    b.load_state_dict(a.state_dict())
    _run(a, 3)
    _run(b, 3)
    assert a.history == b.history
    for k in a.models:
        for (n, va), vb in zip(a.models[k].state_dict().items(), b.models[k].state_dict().values()):
            assert torch.equal(va, vb), n
    with pytest.raises(ValueError, match="LearnerOptions"):
        RegionLearner(model, PushCommandSpace(), LearnerOptions(kappa=5), seed=0).load_state_dict(a.state_dict())


def test_resume_after_an_interruption_equals_the_uninterrupted_run(model, tmp_path):
    cfg = CuriosityConfig(out=str(tmp_path), iterations=7, checkpoint_every=3, kappa=3, updates_per_push=1, batch_size=2,
                          n_candidates=50, consolidate_epochs=5, consolidate_min_pushes=1, progress=False)
    whole = run_loop(model, cfg, "active", 0, tmp_path / "whole")
    with pytest.raises(KeyboardInterrupt):
        run_loop(model, cfg, "active", 0, tmp_path / "killed", stop_after=5)
    assert (tmp_path / "killed" / "checkpoint.pt").exists() and not (tmp_path / "killed" / "result.pt").exists()
    resumed = run_loop(model, cfg, "active", 0, tmp_path / "killed")
    assert resumed["history"] == whole["history"]
    assert resumed["pushes"].batch_size == (7, EPISODE_STEPS)
    assert torch.equal(resumed["pushes"]["next", "polyflap_pose"], whole["pushes"]["next", "polyflap_pose"])
    for k, sd in whole["learner"]["models"].items():
        for name, value in sd.items():
            assert torch.equal(value, resumed["learner"]["models"][k][name]), name
    assert resumed["consolidation"] == whole["consolidation"] and whole["consolidation"]  # the pass ran, identically
    assert not (tmp_path / "killed" / "checkpoint.pt").exists()


def test_random_baselines_pick_uniformly_and_the_single_model_never_splits(model, tmp_path):
    cfg = CuriosityConfig(out=str(tmp_path), iterations=6, kappa=2, updates_per_push=1, batch_size=2, progress=False)
    assert cfg.learner_options("random").epsilon == 1.0 and not cfg.learner_options("random").split
    assert cfg.learner_options("active").epsilon == pytest.approx(0.3)
    res = run_loop(model, cfg, "random", 0, tmp_path / "random")
    assert all(h["random"] for h in res["history"])
    assert all(h["n_regions"] == 1 for h in res["history"])
    with pytest.raises(ValueError, match="methods"):
        dataclasses.replace(cfg, methods=("greedy",))


def test_region_models_replay_the_prior_pushes_of_their_region(model):
    prior = collect_pushes([2, 17, 11], [90.0, 90.0, 70.0], num_workers=1, progress=False)
    push = collect_pushes([17], [95.0], num_workers=1, progress=False)[0]

    def trained(options: LearnerOptions, with_prior: bool):
        learner = RegionLearner(model, PushCommandSpace(), options, prior=prior if with_prior else None, seed=0)
        learner.next_command()
        learner.pending = learner.space.from_motor_command(push["next", "motor_command"][0])
        learner.observe(push)
        return learner.models[0].state_dict()

    opts = LearnerOptions(updates_per_push=2, batch_size=3)
    alone, replayed = trained(opts, False), trained(opts, True)
    ignored = trained(dataclasses.replace(opts, replay_prior=False), True)
    assert any(not torch.equal(alone[k], replayed[k]) for k in alone)  # the prior pushes were trained on
    assert all(torch.equal(alone[k], ignored[k]) for k in alone)
    with pytest.raises(ValueError, match="prior"):
        RegionLearner(model, PushCommandSpace(), prior=prior[0])


def test_consolidation_lowers_each_region_models_error_on_all_its_pushes(model):
    prior = collect_pushes([2, 17, 11, 5, 14], [90.0, 90.0, 70.0, 100.0, 80.0], num_workers=1, progress=False)
    options = LearnerOptions(kappa=3, updates_per_push=1, batch_size=2)
    learner = RegionLearner(model, PushCommandSpace(), options, prior=prior, seed=4)
    _run(learner, 8)
    assert len(learner.models) >= 2
    # A region's pushes: its buffer, then the prior pushes that lie in it; every push in exactly one region.
    prior_regions = learner.iac.regions_of(learner.space.from_motor_command(prior["next", "motor_command"][:, 0]))
    sizes = {}
    for region in learner.iac.regions:
        data = learner.region_pushes(region.id)
        sizes[region.id] = 0 if data is None else int(data.batch_size[0])
        assert sizes[region.id] == region.n_samples + int((prior_regions == region.id).sum())
    assert sum(sizes.values()) == 8 + 5
    before = {k: {n: v.clone() for n, v in m.state_dict().items()} for k, m in learner.models.items()}
    stats = learner.consolidate(epochs=30, lr=1e-2)
    assert set(stats) == {k for k, n in sizes.items() if n}
    for region, s in stats.items():
        assert s["n"] == sizes[region]
        measured = float(sequence_errors(learner.models[region], learner.region_pushes(region)).mean())
        assert s["after"] == pytest.approx(measured, rel=1e-5)
        assert s["after"] < 0.3 * s["before"], (region, s)  # measured: 0.02-0.07 of the error before (an untrained model)
        assert 1 <= s["best_epoch"] <= 30
    for k in learner.models:
        if sizes[k] == 0:  # a region without pushes keeps its model
            assert all(torch.equal(before[k][n], v) for n, v in learner.models[k].state_dict().items())
    assert learner.consolidate(epochs=0) == {}
    with pytest.raises(ValueError, match="holdout"):
        learner.consolidate(epochs=1, holdout=1.0)
    with pytest.raises(ValueError, match="consolidate_epochs"):
        LearnerOptions(consolidate_epochs=-1)
    with pytest.raises(ValueError, match="consolidate_lr"):
        LearnerOptions(consolidate_lr=0.0)


def test_consolidation_leaves_regions_with_fewer_than_min_pushes_as_they_were(model):
    # min_pushes: a region of few pushes keeps its model bit for bit, the others are trained as without it
    prior = collect_pushes([2, 17, 11, 5, 14], [90.0, 90.0, 70.0, 100.0, 80.0], num_workers=1, progress=False)
    options = LearnerOptions(kappa=3, updates_per_push=1, batch_size=2)
    learner = RegionLearner(model, PushCommandSpace(), options, prior=prior, seed=4)
    _run(learner, 8)
    sizes = {k: 0 if learner.region_pushes(k) is None else int(learner.region_pushes(k).batch_size[0]) for k in learner.models}
    cut = max(sizes.values())  # only the largest regions are consolidated
    assert any(0 < n < cut for n in sizes.values()), sizes
    twin = RegionLearner(model, PushCommandSpace(), options, prior=prior, seed=4)
    twin.load_state_dict(learner.state_dict())
    before = {k: {n: v.clone() for n, v in m.state_dict().items()} for k, m in learner.models.items()}
    stats = learner.consolidate(epochs=5, lr=1e-2, min_pushes=cut)
    assert set(stats) == {k for k, n in sizes.items() if n >= cut}
    for k, m in learner.models.items():
        same = all(torch.equal(before[k][n], v) for n, v in m.state_dict().items())
        assert same == (sizes[k] < cut), (k, sizes[k])
    # the option is the default of the call; a learner without it consolidates the small regions too
    twin.options = dataclasses.replace(options, consolidate_min_pushes=cut)
    assert set(twin.consolidate(epochs=5, lr=1e-2)) == set(stats)
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="min_pushes"):
            learner.consolidate(epochs=1, min_pushes=bad)
    with pytest.raises(ValueError, match="consolidate_min_pushes"):
        LearnerOptions(consolidate_min_pushes=0)


def test_a_state_saved_before_consolidate_min_pushes_existed_still_loads(model):
    learner = RegionLearner(model, PushCommandSpace(), LearnerOptions(kappa=3, updates_per_push=1, batch_size=2), seed=2)
    _run(learner, 2)
    state = learner.state_dict()
    del state["options"]["consolidate_min_pushes"]  # what stop 19's files hold
    fresh = RegionLearner(model, PushCommandSpace(), LearnerOptions(kappa=3, updates_per_push=1, batch_size=2), seed=2)
    fresh.load_state_dict(state)
    assert fresh.history == learner.history
    other = RegionLearner(model, PushCommandSpace(),
                          LearnerOptions(kappa=3, updates_per_push=1, batch_size=2, consolidate_min_pushes=8), seed=2)
    with pytest.raises(ValueError, match="LearnerOptions"):
        other.load_state_dict(state)  # an old state meant min_pushes 1


def test_consolidation_with_a_holdout_keeps_the_best_epoch_on_the_held_out_share(model):
    prior = collect_pushes([2, 17, 11, 5, 14, 8], [90.0, 90.0, 70.0, 100.0, 80.0, 110.0], num_workers=1, progress=False)
    learner = RegionLearner(model, PushCommandSpace(), LearnerOptions(split=False, updates_per_push=1, batch_size=2),
                            prior=prior, seed=5)
    stats = learner.consolidate(epochs=5, holdout=0.5)
    assert stats[0]["n"] == 6 and 1 <= stats[0]["best_epoch"] <= 5 and stats[0]["after"] < stats[0]["before"]


def test_every_method_gets_the_same_consolidation_over_all_its_pushes(model, tmp_path):
    d0 = collect_pushes([2, 17, 11], [90.0, 90.0, 70.0], num_workers=1, progress=False)
    cfg = CuriosityConfig(out=str(tmp_path), iterations=6, kappa=3, updates_per_push=1, batch_size=2, n_candidates=50,
                          consolidate_epochs=3, consolidate_min_pushes=1, progress=False)
    for method in ("active", "random", "random_regions"):
        res = run_loop(model, cfg, method, 0, tmp_path / method, d0=d0)
        stats = res["consolidation"]
        # Each machine's models trained on D_0 plus its own D_1, each push once, in its region.
        assert sum(s["n"] for s in stats.values()) == 6 + 3, method
        if method == "random":
            assert list(stats) == [0]
        assert all(s["after"] < s["before"] for s in stats.values()), method
        changed = [k for k, sd in res["models_before_consolidation"].items()
                   if any(not torch.equal(v, res["learner"]["models"][k][n]) for n, v in sd.items())]
        assert sorted(changed) == sorted(stats), method
    none = run_loop(model, dataclasses.replace(cfg, consolidate_epochs=0), "random", 0, tmp_path / "none", d0=d0)
    assert none["consolidation"] == {}


def test_region_learner_takes_any_interest_model(model):
    import functools

    from curio.intrinsic import IAC, RIAC, ErrorMaxInterest, UniformInterest

    space = PushCommandSpace()
    options = LearnerOptions(kappa=4, updates_per_push=1, batch_size=2)
    # Default: the paper's IAC, drawing exactly what an IAC built the old way draws.
    default = RegionLearner(model, space, options, seed=3)
    assert type(default.iac) is IAC
    tau, theta = options.windows()
    ref = IAC(space.low, space.high, kappa=4, tau=tau, theta=theta, epsilon=0.3, n_candidates=1000, seed=7,
              candidate_sampler=space.sampler)
    assert torch.equal(default.next_command(), ref.sample())
    # A factory: built with the learner's options, seed and the space's sampler; the loop runs and splits.
    learner = RegionLearner(model, space, options, seed=3, interest=ErrorMaxInterest)
    assert type(learner.iac) is ErrorMaxInterest and learner.iac.options.kappa == 4
    results = _observe_pushes(learner, 6)
    assert len(learner.iac.events) >= 1
    assert sorted(learner.models) == sorted(r.id for r in learner.iac.regions)
    assert results[-1]["region"] in learner.models and len(results) == 6
    flat = RegionLearner(model, space, options, interest=functools.partial(UniformInterest, partition=False))
    assert not flat.iac.partition and flat.iac.options.epsilon == 1.0
    # An instance is used as it is.
    riac = RIAC(space.low, space.high, kappa=5, tau=2, theta=3, seed=0, candidate_sampler=space.sampler)
    assert RegionLearner(model, space, options, interest=riac).iac is riac
    with pytest.raises(ValueError, match="interest"):
        RegionLearner(model, space, options, interest="riac")
    with pytest.raises(ValueError, match="interest"):
        RegionLearner(model, space, options, interest=lambda *a, **k: object())
    used = RIAC(space.low, space.high, kappa=5, tau=2, theta=3, seed=0, candidate_sampler=space.sampler)
    c = used.sample()
    used.update(c, torch.zeros(3, 12), 0.1)
    with pytest.raises(ValueError, match="interest must have no samples"):
        RegionLearner(model, space, options, interest=used)
    with pytest.raises(ValueError, match="box"):
        RegionLearner(model, space, options, interest=RIAC(torch.zeros(4), torch.ones(4), kappa=5, tau=2, theta=3))


def _observe_pushes(learner: RegionLearner, n: int) -> list:
    """Makes n pushes of the learner's commands and observes each; the observe() results."""
    from curio.envs import HoldCommand

    env = make_push_env()
    return [learner.observe(env.rollout(EPISODE_STEPS, HoldCommand(learner.next_action()))) for _ in range(n)]


def test_commands_drawn_ahead_are_those_drawn_one_per_push_and_survive_a_state_round_trip(model):
    from curio.intrinsic import IAC, UniformInterest
    from curio.envs import rollout_pushes

    opts = LearnerOptions(kappa=3, epsilon=1.0, updates_per_push=1, batch_size=2)
    one = RegionLearner(model, PushCommandSpace(), opts, seed=4, interest=UniformInterest)
    ahead = RegionLearner(model, PushCommandSpace(), opts, seed=4, interest=UniformInterest)
    drawn = ahead.next_commands(5)
    assert drawn.shape == (5, ahead.space.dim) and torch.equal(ahead.next_command(), drawn[0])
    assert torch.equal(ahead.next_commands(3), drawn[:3])  # asking again draws nothing new
    pushes = rollout_pushes(torch.stack([ahead.space.action(c) for c in drawn]))
    restored = None
    for i in range(5):
        assert torch.equal(one.next_command(), drawn[i])
        one.observe(rollout_pushes(one.next_action()[None])[0])
        ahead.observe(pushes[i])
        if i == 1:  # a state saved with three commands still queued continues with them
            restored = RegionLearner(model, PushCommandSpace(), opts, seed=99, interest=UniformInterest)
            restored.load_state_dict(ahead.state_dict())
            assert torch.equal(restored.next_commands(3), drawn[2:])
    assert one.history == ahead.history
    assert all(torch.equal(one.models[k].state_dict()[n], v) for k in one.models for n, v in ahead.models[k].state_dict().items())
    assert ahead.state_dict()["queued"] is None
    with pytest.raises(ValueError, match="stateless_choice"):
        RegionLearner(model, PushCommandSpace(), LearnerOptions(kappa=3), seed=0, interest=IAC).next_commands(2)
    for bad in (0, 2.0, True):
        with pytest.raises(ValueError, match="n must be an int >= 1"):
            ahead.next_commands(bad)
    bad_state = ahead.state_dict()
    bad_state["queued"] = torch.zeros(2, ahead.space.dim + 1)
    with pytest.raises(ValueError, match="queued"):
        restored.load_state_dict(bad_state)
