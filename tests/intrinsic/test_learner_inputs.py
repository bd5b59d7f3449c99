"""Bad input to the region learner: refused by name, before anything changes."""

from __future__ import annotations

import pytest
import torch

from _compare import assert_load_refused, same_state

from curio.envs import EPISODE_STEPS, PushCommandSpace, collect_pushes, make_push_env
from curio.intrinsic import LearnerOptions, RegionLearner
from curio.world_models import LSTMWorldModel


@pytest.fixture(scope="module")
def pushes():
    return collect_pushes([2, 17, 11, 5], [90.0, 90.0, 70.0, 100.0], num_workers=1, progress=False)


@pytest.fixture(scope="module")
def model(pushes):
    m = LSTMWorldModel(generator=torch.Generator().manual_seed(0))
    m.fit_normalization(pushes)
    return m



def _learner(model, **kw) -> RegionLearner:
    return RegionLearner(model, PushCommandSpace(), LearnerOptions(kappa=3, updates_per_push=1, batch_size=2), seed=0, **kw)


def _feed(learner: RegionLearner, push) -> dict:
    learner.next_command()
    learner.pending = learner.space.from_motor_command(push["next", "motor_command"][0])
    return learner.observe(push)


def _nan_pose(p):
    p = p.clone()
    p["next", "polyflap_pose"][3] = float("nan")
    return p


def _inf_effector(p):
    p = p.clone()
    p["next", "effector_pose"][3] = float("inf")
    return p


_BAD_PUSHES = [
    ("nan polyflap pose", _nan_pose, r"NaN or infinite values in \[\('next', 'polyflap_pose'\)\]"),
    ("inf effector pose", _inf_effector, r"NaN or infinite values in \[\('next', 'effector_pose'\)\]"),
    ("float64", lambda p: p.double(), r"do not have the shapes and dtypes"),
    ("50 steps", lambda p: p[:50], r"push has 50 steps, but the pushes the learner holds have 91"),
    ("missing effector pose", lambda p: p.exclude(("next", "effector_pose")),
     r"push lacks the entries \[\('next', 'effector_pose'\)\]"),
    ("missing an entry no one reads", lambda p: p.exclude("action"), r"push must have the entries .* lacks \['action'\]"),
    ("polyflap pose of another size", lambda p: p.clone().set(("next", "polyflap_pose"), torch.zeros(91, 5)),
     r"push\[\('next', 'polyflap_pose'\)\] must be \[91, 6\]"),
]


@pytest.mark.parametrize(("what", "corrupt", "match"), _BAD_PUSHES, ids=[c[0] for c in _BAD_PUSHES])
def test_a_bad_push_is_refused_before_anything_changes(model, pushes, what, corrupt, match):
    learner = _learner(model)
    _feed(learner, pushes[0])
    _feed(learner, pushes[1])
    learner.next_command()
    learner.pending = learner.space.from_motor_command(pushes[2]["next", "motor_command"][0])
    before = learner.state_dict()
    with pytest.raises(ValueError, match=match):
        learner.observe(corrupt(pushes[2]))
    assert same_state(learner.state_dict(), before), what
    # a valid push after the refused one is learned as if nothing had come: as a learner that never saw the bad push
    twin = _learner(model)
    twin.load_state_dict(before)
    a, b = learner.observe(pushes[2]), twin.observe(pushes[2])
    assert a["error"] == b["error"] and learner.iac.n_samples == 3 and len(learner.history) == 3
    assert same_state(learner.state_dict(), twin.state_dict())


def test_a_first_push_of_other_steps_or_without_the_keys_is_refused_by_name(model, pushes):
    learner = _learner(model, command_key="nope")
    with pytest.raises(ValueError, match=r"push lacks the entries \['nope'\]"):
        learner.observe(pushes[0])
    learner = _learner(model, outcome_keys=["nope"])
    with pytest.raises(ValueError, match=r"push lacks the entries \['nope'\]"):
        learner.observe(pushes[0])
    assert learner.iac.n_samples == 0 and learner.history == [] and len(learner.buffers[0]) == 0
    with pytest.raises(ValueError, match="push must be a TensorDict"):
        learner.observe(torch.zeros(91, 3))
    learner = _learner(model, prior=pushes)
    with pytest.raises(ValueError, match=r"push has 50 steps, but the prior pushes the learner replays have 91"):
        learner.observe(pushes[0][:50])
    assert len(learner.buffers[0]) == 0


def test_a_short_push_is_learned_when_nothing_else_fixes_the_steps(model, pushes):
    learner = _learner(model)
    out = _feed(learner, pushes[0][:50])
    assert out["region"] == 0 and learner.iac.n_samples == 1


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"epsilon": "0.3"}, "LearnerOptions.epsilon must be a real number"),
    ({"epsilon": None}, "LearnerOptions.epsilon must be a real number"),
    ({"consolidate_lr": "x"}, "LearnerOptions.consolidate_lr must be None or a real number"),
    ({"consolidate_lr_decay": "x"}, "LearnerOptions.consolidate_lr_decay must be None or a real number"),
    ({"consolidate_holdout": "x"}, "LearnerOptions.consolidate_holdout must be a real number"),
    ({"split": "no"}, "LearnerOptions.split must be a bool"),
    ({"replay_prior": "no"}, "LearnerOptions.replay_prior must be a bool"),
])
def test_learner_options_refuse_values_of_the_wrong_type_by_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        LearnerOptions(**kwargs)


def test_learner_options_still_take_ints_where_floats_are_expected():
    assert LearnerOptions(epsilon=0, consolidate_holdout=0, consolidate_lr=1).epsilon == 0


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"seed": 1.7}, r"seed must be an int in \[0, 2\*\*63\), got 1.7"),
    ({"seed": "x"}, "seed must be an int"),
    ({"seed": True}, "seed must be an int"),
    ({"seed": -1}, "seed must be an int"),
    ({"seed": 2**70}, "seed must be an int"),
    ({"options": {"kappa": 3}}, "options must be None or a LearnerOptions, got dict"),
    ({"train_config": {"lr": 0.1}}, "train_config must be None or a TrainConfig, got dict"),
    ({"prior": torch.zeros(3, 91)}, "prior must be None or a TensorDict of pushes"),
])
def test_region_learner_refuses_bad_arguments_by_name(model, kwargs, match):
    with pytest.raises(ValueError, match=match):
        RegionLearner(model, PushCommandSpace(), **kwargs)


def test_region_learner_refuses_no_model_and_bad_prior_pushes_at_construction(model, pushes):
    with pytest.raises(ValueError, match=r"model must be an LSTMWorldModel or a torch.nn.Module .*\(curio.intrinsic.WorldModel\), got NoneType"):
        RegionLearner(None, PushCommandSpace())
    out = pushes.clone()
    out["next", "motor_command"][0, :, 0] = 99.0
    with pytest.raises(ValueError, match="prior's commands .* must lie in the command space's box"):
        RegionLearner(model, PushCommandSpace(), LearnerOptions(kappa=3), prior=out)
    with pytest.raises(ValueError, match=r"prior lacks the entries \[\('next', 'motor_command'\)\]"):
        RegionLearner(model, PushCommandSpace(), prior=pushes.exclude(("next", "motor_command")))
    with pytest.raises(ValueError, match=r"prior lacks the entries \['nope'\]"):
        RegionLearner(model, PushCommandSpace(), command_key="nope", prior=pushes)
    nan = pushes.clone()
    nan["next", "polyflap_pose"][0] = float("nan")
    with pytest.raises(ValueError, match=r"prior\[\('next', 'polyflap_pose'\)\] has NaN"):
        RegionLearner(model, PushCommandSpace(), prior=nan)
    RegionLearner(model, PushCommandSpace(), LearnerOptions(replay_prior=False), prior=nan)  # not replayed: not read


def _first(state: dict) -> int:
    return sorted(state["optimizers"])[0]


def _nan_adam(state):
    opt = state["optimizers"][_first(state)]
    next(iter(opt["state"].values()))["exp_avg"].fill_(float("nan"))


def _other_box(state):
    state["iac"]["low"] = state["iac"]["low"] - 1.0
    for node in state["iac"]["nodes"]:
        if isinstance(node, dict) and "low" in node:
            node["low"] = node["low"] - 1.0


_BAD_STATES = [
    ("nan adam state", _nan_adam, r"region \d+'s optimizer state has NaN or infinite values"),
    ("nan lr", lambda s: s["optimizers"][_first(s)]["param_groups"][0].__setitem__("lr", float("nan")),
     r"region \d+'s optimizer state has NaN or infinite values"),
    ("interest model over another box", _other_box, r"state's interest-model box .* is not the learner's command space's"),
    ("pending command outside the box", lambda s: s["pending"].fill_(1e6), r"state's pending command .* must lie in the command space's box"),
    ("queued commands outside the box", lambda s: s.__setitem__("queued", torch.full((2, 4), 1e6, dtype=torch.float64)),
     r"state's queued commands must lie in the command space's box"),
    ("history of no dicts", lambda s: s.__setitem__("history", [1, 2, "x"]), r"state's history must be a list of dicts"),
]


@pytest.mark.parametrize(("what", "corrupt", "match"), _BAD_STATES, ids=[c[0] for c in _BAD_STATES])
def test_a_bad_state_is_refused_and_leaves_the_learner_as_it_was(model, pushes, what, corrupt, match):
    learner = _learner(model)
    for p in pushes[:3]:
        _feed(learner, p)
    learner.next_command()
    state = learner.state_dict()
    corrupt(state)
    before = assert_load_refused(learner, state, match, what)
    twin = _learner(model)
    twin.load_state_dict(before)
    learner.pending = twin.pending = None
    a, b = _feed(learner, pushes[3]), _feed(twin, pushes[3])
    assert a["error"] == b["error"] and all(torch.isfinite(q).all() for m in learner.models.values() for q in m.parameters())
    assert same_state(learner.state_dict(), twin.state_dict())


def test_pushes_with_entries_the_prior_lacks_replay_the_prior_all_the_same(model, pushes):
    # the prior (say D_0 from a file) lacks an entry the collector's pushes carry: replaying it trains on the
    # entries both hold, and the model's are among them, so the numbers are those of pushes without the entry
    prior = pushes[:2].clone()
    extra = pushes.clone()
    extra.set("collector_note", torch.ones(*pushes.batch_size, 1))
    opts = LearnerOptions(kappa=3, updates_per_push=2, batch_size=4)
    with_extra = RegionLearner(model, PushCommandSpace(), opts, prior=prior, seed=0)
    plain = RegionLearner(model, PushCommandSpace(), opts, prior=prior, seed=0)
    for i in range(2, 4):
        a, b = _feed(with_extra, extra[i]), _feed(plain, pushes[i])
        assert a["error"] == b["error"]
    for k in plain.models:
        assert all(torch.equal(p, q) for p, q in zip(with_extra.models[k].parameters(), plain.models[k].parameters()))


def test_push_region_learner_refuses_a_space_of_other_start_positions(model):
    """The action's first entry is an index among the env's positions: another list would push from elsewhere."""
    from curio.envs import make_push_env
    from curio.experiments import push_region_learner

    env = make_push_env(start_positions=[10, 17])
    assert push_region_learner(env, model, seed=0, space=PushCommandSpace([10, 17])).space.start_positions == (10, 17)
    for other in ([17], [1, 10, 17]):
        with pytest.raises(ValueError, match=r"space's start positions .* must be the env's \[10, 17\]"):
            push_region_learner(env, model, seed=0, space=PushCommandSpace(other))
    with pytest.raises(ValueError, match="space must be None or a PushCommandSpace"):
        push_region_learner(env, model, seed=0, space="all")


def test_push_region_learner_without_a_model_starts_with_errors_on_the_pushes_scale():
    """Its untrained model's normalisation is fitted on a seeded batch of pushes, not on one probe push."""
    from curio.envs import HoldCommand
    from curio.experiments import push_region_learner

    env = make_push_env()
    learner = push_region_learner(env, seed=0)
    fresh = {k: v.clone() for k, v in learner.models[0].state_dict().items()}
    errors = [learner.observe(env.rollout(EPISODE_STEPS, HoldCommand(learner.next_action())))["error"] for _ in range(12)]
    # normalised units: an untrained model errs by a few units a push (one probe push gave 1,500-5,900)
    assert max(errors) < 20.0 and sum(errors) / len(errors) < 5.0
    again = push_region_learner(env, seed=0).models[0].state_dict()
    assert fresh.keys() == again.keys() and all(torch.equal(v, again[k]) for k, v in fresh.items())
    other = push_region_learner(env, seed=1).models[0].state_dict()
    assert any(not torch.equal(v, other[k]) for k, v in fresh.items() if k.startswith("features"))
