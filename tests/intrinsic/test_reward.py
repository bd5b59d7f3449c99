"""Tests of the intrinsic-reward transforms on the real push environment and world model."""

from __future__ import annotations

import math

import pytest
import torch
from torchrl.envs import Compose, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from curio.envs import HoldCommand, command_to_action, make_push_env
from curio.intrinsic import EMPTY_REGION_SCORE, IAC
from curio.intrinsic._reward import LearningProgressReward, PredictionErrorReward
from curio.world_models import LSTMWorldModel, WorldModelTrainer, make_train_config

torch.set_num_threads(1)

COMMANDS = ((5, 90.0), (10, 75.0))
T = 91


def _action(i: int) -> torch.Tensor:
    return command_to_action(*COMMANDS[i])


@pytest.fixture(scope="module")
def pushes():
    """Two real pushes [2, 91] (one per command)."""
    env = make_push_env()
    return torch.stack([env.rollout(T, HoldCommand(_action(i))) for i in range(2)])


@pytest.fixture(scope="module")
def model(pushes):
    """An untrained model with its normalisation fitted on the pushes."""
    m = LSTMWorldModel(generator=torch.Generator().manual_seed(0))
    m.fit_normalization(pushes)
    return m


def _rollout(transform, i: int = 0, steps: int = T, **kwargs):
    env = TransformedEnv(make_push_env(), transform)
    return env.rollout(steps, HoldCommand(_action(i)), **kwargs)


def _independent_errors(model, push, physical: bool = False):
    """Squared errors [T - 1] of the recurrent-mode predictions of a whole push against the next poses."""
    keys = [("next", "motor_command"), ("next", "effector_pose"), ("next", "polyflap_pose"), "is_init"]
    with torch.no_grad():
        out = model(push.select(*keys).clone())
    pred = out["next", "polyflap_pose_pred"][:-1]
    target = push["next", "polyflap_pose"][1:]
    diff = pred - target
    if not physical:
        diff = diff / model.features.polyflap_scale
    return diff.pow(2).sum(-1)


def _theta_iac(**kwargs) -> IAC:
    return IAC(torch.tensor([math.pi / 3]), torch.tensor([2 * math.pi / 3]), kappa=4, tau=1, theta=2, seed=0, **kwargs)


def _theta(m: torch.Tensor) -> torch.Tensor:
    return m[-1:].double()


# ---------------------------------------------------------------- specs


def test_check_env_specs_each_transform_and_composed(model):
    check_env_specs(TransformedEnv(make_push_env(), Compose(PredictionErrorReward(model))))
    check_env_specs(TransformedEnv(make_push_env(), Compose(LearningProgressReward(_theta_iac(), command_fn=_theta))))
    both = Compose(
        PredictionErrorReward(model, reward_key="pe_reward", add_to_reward=True, normalize=True),
        LearningProgressReward(_theta_iac(), command_fn=_theta, reward_key="lp_reward", add_to_reward=True),
    )
    env = TransformedEnv(make_push_env(), both)
    check_env_specs(env)
    assert "pe_reward" in env.full_reward_spec.keys() and "lp_reward" in env.full_reward_spec.keys()
    # the carried state is declared both as observation and as state
    assert ("world_model_state", "recurrent_state_h") in env.full_state_spec.keys(True, True)
    assert ("world_model_state", "prediction") in env.full_observation_spec.keys(True, True)


def test_check_env_specs_batched(model):
    env = TransformedEnv(SerialEnv(2, make_push_env), PredictionErrorReward(model))
    try:
        check_env_specs(env)
        assert env.full_reward_spec["intrinsic_reward"].shape == (2, 1)
    finally:
        env.close()


# ---------------------------------------------------------------- prediction error


@pytest.mark.parametrize("units", ["normalized", "physical"])
def test_prediction_error_matches_independent_computation(model, units):
    td = _rollout(PredictionErrorReward(model, units=units))
    r = td["next", "intrinsic_reward"]
    assert r.shape == (T, 1) and r.dtype == torch.float32
    assert r[0].item() == 0.0
    expected = _independent_errors(model, td, physical=units == "physical")
    torch.testing.assert_close(r[1:, 0], expected, atol=1e-5, rtol=1e-5)
    assert (r[1:] > 0).all()


def test_prediction_error_resets_between_episodes(model):
    td = _rollout(PredictionErrorReward(model), steps=T + 5, break_when_any_done=False)
    r = td["next", "intrinsic_reward"][:, 0]
    assert bool(td["is_init"][T]) and r[T].item() == 0.0
    # the same command again: the second episode repeats the first one's rewards
    torch.testing.assert_close(r[T : T + 5], r[:5], atol=1e-6, rtol=1e-6)


def test_forward_relabels_stored_trajectories(model, pushes):
    transform = PredictionErrorReward(model)
    td = _rollout(transform)
    relabelled = transform.forward(td.clone())
    torch.testing.assert_close(relabelled["next", "intrinsic_reward"], td["next", "intrinsic_reward"], atol=1e-5, rtol=1e-5)
    batch = transform.forward(pushes.clone())
    assert batch["next", "intrinsic_reward"].shape == (2, T, 1)
    torch.testing.assert_close(batch["next", "intrinsic_reward"][0], td["next", "intrinsic_reward"], atol=1e-5, rtol=1e-5)


def test_trained_model_gives_lower_reward(model, pushes):
    trained = model.clone()
    trainer = WorldModelTrainer(trained, make_train_config(lr=1e-2))
    torch.manual_seed(0)
    for _ in range(200):
        trainer.step(pushes)
    before = _rollout(PredictionErrorReward(model))["next", "intrinsic_reward"].sum()
    after = _rollout(PredictionErrorReward(trained))["next", "intrinsic_reward"].sum()
    assert after < 0.1 * before


def test_add_to_reward_and_scale(model):
    plain = _rollout(PredictionErrorReward(model))
    added = _rollout(PredictionErrorReward(model, add_to_reward=True, scale=0.25))
    intrinsic = added["next", "intrinsic_reward"]
    torch.testing.assert_close(intrinsic, plain["next", "intrinsic_reward"])
    torch.testing.assert_close(added["next", "reward"], plain["next", "reward"] + 0.25 * intrinsic)


def test_normalize_keeps_running_stats_as_buffers(model):
    raw = _rollout(PredictionErrorReward(model))["next", "intrinsic_reward"][1:, 0]
    transform = PredictionErrorReward(model, normalize=True)
    state = transform.state_dict()
    assert {"reward_mean", "reward_var", "reward_count"} <= set(state)
    assert {k for k, _ in transform.named_buffers()} >= {"reward_mean", "reward_var", "reward_count"}
    env = TransformedEnv(make_push_env(), transform)
    policy = HoldCommand(_action(0))
    r = env.rollout(T, policy)["next", "intrinsic_reward"][:, 0]
    assert r[0].item() == 0.0
    assert transform.reward_count.item() == T - 1  # the first step (no prediction) is not counted
    torch.testing.assert_close(transform.reward_mean, raw.mean(), rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(transform.reward_var, raw.var(unbiased=False), rtol=1e-4, atol=1e-6)
    # the last reward is divided by the std of all the rewards seen
    torch.testing.assert_close(r[-1], raw[-1] / raw.var(unbiased=False).sqrt(), rtol=1e-4, atol=1e-6)
    assert transform.state_dict()["reward_count"].item() == T - 1
    # frozen statistics are used without updating them; a copy loads them
    transform.update_stats = False
    frozen = env.rollout(T, policy)["next", "intrinsic_reward"][:, 0]
    assert transform.reward_count.item() == T - 1
    torch.testing.assert_close(frozen[1:], raw / raw.var(unbiased=False).sqrt(), rtol=1e-4, atol=1e-6)
    other = PredictionErrorReward(model, normalize=True)
    other.load_state_dict(transform.state_dict())
    assert other.reward_count.item() == T - 1


def test_normalize_leaves_the_first_reward_undivided_and_clips(model):
    """One reward has no variance (it reads 0): it is not divided by sqrt(1e-8); reward_clip bounds the rest."""
    raw = _rollout(PredictionErrorReward(model))["next", "intrinsic_reward"][1:, 0]
    r = _rollout(PredictionErrorReward(model, normalize=True))["next", "intrinsic_reward"][1:, 0]
    assert r[0].item() == pytest.approx(raw[0].item(), rel=1e-6)  # was raw[0] * 1e4
    # from the second reward on: divided by the running std of the rewards so far
    std2 = raw[:2].var(unbiased=False).sqrt()
    torch.testing.assert_close(r[1], raw[1] / std2, rtol=1e-4, atol=1e-6)
    clipped = _rollout(PredictionErrorReward(model, normalize=True, reward_clip=5.0))["next", "intrinsic_reward"][1:, 0]
    assert clipped.abs().max().item() <= 5.0
    torch.testing.assert_close(clipped, r.clamp(-5.0, 5.0))
    assert (r.abs() > 5.0).any()  # the clip did something here


def test_batched_serial_env_matches_single_envs(model):
    env = TransformedEnv(SerialEnv(2, make_push_env), PredictionErrorReward(model))
    try:
        actions = torch.stack([_action(0), _action(1)])
        td = env.rollout(T, HoldCommand(actions))
        assert td.batch_size == (2, T)
        r = td["next", "intrinsic_reward"]
        assert r.shape == (2, T, 1) and (r[:, 0] == 0).all()
        for i in range(2):
            single = _rollout(PredictionErrorReward(model), i=i)
            torch.testing.assert_close(r[i], single["next", "intrinsic_reward"], atol=1e-5, rtol=1e-5)
        # a partial reset zeroes the carried state of the reset env only
        out = env.reset()
        out = env.step(out.set("action", actions))
        out = step_mdp(out)
        h_before = out["world_model_state", "recurrent_state_h"].clone()
        assert (h_before != 0).all(-1).all()
        out.set("_reset", torch.tensor([[True], [False]]))
        out = env.reset(out)
        h = out["world_model_state", "recurrent_state_h"]
        assert (h[0] == 0).all() and torch.equal(h[1], h_before[1])
        assert not out["world_model_state", "has_prediction"][0] and out["world_model_state", "has_prediction"][1]
    finally:
        env.close()


def test_custom_keys(model):
    transform = PredictionErrorReward(model, reward_key="curiosity", state_key=("wm", "s"))
    td = _rollout(transform)
    assert "curiosity" in td["next"].keys() and "intrinsic_reward" not in td["next"].keys()
    assert ("wm", "s", "prediction") in td.keys(True, True)


# ---------------------------------------------------------------- learning progress


def test_learning_progress_equals_iac_interest_and_follows_updates():
    iac = _theta_iac()
    env = TransformedEnv(make_push_env(), LearningProgressReward(iac, command_fn=_theta))
    policy = HoldCommand(_action(0))
    command = torch.tensor([math.radians(COMMANDS[0][1])], dtype=torch.float64)
    # a region without samples: empty_reward (0), not the -1e5 ranking sentinel
    assert (env.rollout(T, policy)["next", "intrinsic_reward"] == 0).all()
    for error in (1.0, 0.6):
        iac.update(command, torch.zeros(3, 2), error)
    r1 = env.rollout(T, policy)["next", "intrinsic_reward"]
    lp1 = iac.interest(iac.region_of(command))
    assert r1.shape == (T, 1)
    torch.testing.assert_close(r1, torch.full((T, 1), lp1))
    assert lp1 != 0
    iac.update(command, torch.zeros(3, 2), 0.1)
    r2 = env.rollout(T, policy)["next", "intrinsic_reward"]
    lp2 = iac.interest(iac.region_of(command))
    assert lp2 != lp1
    torch.testing.assert_close(r2, torch.full((T, 1), lp2))


def test_learning_progress_batched_and_added_to_reward():
    iac = _theta_iac()
    for th, errors in ((60.0, (1.0, 0.5)), (80.0, (1.0, 0.9)), (100.0, (0.2, 0.8)), (115.0, (1.0, 0.1)), (70.0, (0.5,))):
        for e in errors:
            iac.update(torch.tensor([math.radians(th)], dtype=torch.float64), torch.full((2, 1), th), e)
    assert len(iac.regions) > 1
    env = TransformedEnv(SerialEnv(2, make_push_env), LearningProgressReward(iac, command_fn=_theta, add_to_reward=True, scale=2.0))
    try:
        actions = torch.stack([_action(0), _action(1)])
        td = env.rollout(5, HoldCommand(actions))
        r = td["next", "intrinsic_reward"]
        assert r.shape == (2, 5, 1)
        for i in range(2):
            region = iac.region_of(torch.tensor([math.radians(COMMANDS[i][1])], dtype=torch.float64))
            expected = iac.interest(region)
            expected = 0.0 if expected == -1e5 else expected
            torch.testing.assert_close(r[i], torch.full((5, 1), expected))
        base = make_push_env().rollout(5, HoldCommand(_action(0)))["next", "reward"]
        torch.testing.assert_close(td["next", "reward"][0], base + 2.0 * r[0])
    finally:
        env.close()


def test_learning_progress_forward_and_command_fn_none(pushes):
    iac = _theta_iac()
    iac.update(torch.tensor([math.pi / 2], dtype=torch.float64), torch.zeros(1, 1), 1.0)
    iac.update(torch.tensor([math.pi / 2], dtype=torch.float64), torch.zeros(1, 1), 0.5)
    lp = iac.interest(0)
    assert lp == pytest.approx(0.25)  # tau=1, theta=2: mean(1.0) - mean(1.0, 0.5)
    out = LearningProgressReward(iac, command_fn=_theta).forward(pushes.clone())
    torch.testing.assert_close(out["next", "intrinsic_reward"], torch.full((2, T, 1), lp))
    none = LearningProgressReward(iac, command_fn=lambda m: None).forward(pushes.clone())
    assert (none["next", "intrinsic_reward"] == 0).all()


def test_learning_progress_empty_reward_none_and_non_zero(pushes):
    iac = _theta_iac()  # no sample yet: its one region scores the ranking sentinel
    assert iac.interest(0) == EMPTY_REGION_SCORE
    sentinel = LearningProgressReward(iac, command_fn=_theta, empty_reward=None).forward(pushes.clone())
    torch.testing.assert_close(sentinel["next", "intrinsic_reward"], torch.full((2, T, 1), EMPTY_REGION_SCORE))
    given = LearningProgressReward(iac, command_fn=_theta, empty_reward=-0.75).forward(pushes.clone())
    torch.testing.assert_close(given["next", "intrinsic_reward"], torch.full((2, T, 1), -0.75))
    # a region with samples is scored by its progress, whatever empty_reward says
    iac.update(torch.tensor([math.pi / 2], dtype=torch.float64), torch.zeros(1, 1), 1.0)
    iac.update(torch.tensor([math.pi / 2], dtype=torch.float64), torch.zeros(1, 1), 0.5)
    for empty in (None, -0.75):
        out = LearningProgressReward(iac, command_fn=_theta, empty_reward=empty).forward(pushes.clone())
        torch.testing.assert_close(out["next", "intrinsic_reward"], torch.full((2, T, 1), 0.25))


def test_learning_progress_reads_a_command_key_of_the_steps_input():
    # "action" is in the step's input only (the push records the motor command under "next"): an IAC over the action box
    iac = IAC(-torch.ones(2, dtype=torch.float64), torch.ones(2, dtype=torch.float64), kappa=4, tau=1, theta=2, seed=0)
    for error in (1.0, 0.5):
        iac.update(_action(0).double(), torch.zeros(1, 1), error)
    lp = iac.interest(iac.region_of(_action(0).double()))
    assert lp == pytest.approx(0.25)
    td = _rollout(LearningProgressReward(iac, command_key="action", command_fn=lambda a: a.double()), steps=5)
    assert "action" not in td["next"].keys()
    torch.testing.assert_close(td["next", "intrinsic_reward"], torch.full((5, 1), lp))


@pytest.mark.parametrize("key", ["no_such_command", ("next", "no_such_command")])
def test_learning_progress_missing_command_key_raises_naming_it(pushes, key):
    with pytest.raises(ValueError, match="command_key .*no_such_command"):
        _rollout(LearningProgressReward(_theta_iac(), command_key=key, command_fn=_theta), steps=2)
    with pytest.raises(ValueError, match="command_key .*no_such_command"):
        LearningProgressReward(_theta_iac(), command_key=key, command_fn=_theta).forward(pushes.clone())


def test_add_to_reward_without_the_env_reward_raises_naming_it(pushes):
    transform = LearningProgressReward(_theta_iac(), command_fn=_theta, add_to_reward=True, env_reward_key="no_reward")
    with pytest.raises(ValueError, match="env_reward_key 'no_reward'"):
        transform.forward(pushes.clone())


def test_prediction_error_forward_needs_a_time_dimension(model, pushes):
    with pytest.raises(ValueError, match=r"time dimension \[\.\.\., T\]"):
        PredictionErrorReward(model).forward(pushes[0, 0].clone())


def test_learning_progress_command_outside_box_raises():
    env = TransformedEnv(make_push_env(), LearningProgressReward(_theta_iac()))  # identity: a 7-D command
    with pytest.raises(ValueError, match="command_fn"):
        env.rollout(2, HoldCommand(_action(0)))


class _LinearForwardModel(torch.nn.Module):
    """f(s_t, a_t) = W [p_t, a_t] + b: a stateless forward model of the polyflap pose (ICM's kind)."""

    def __init__(self):
        super().__init__()
        self.linear = torch.nn.Linear(8, 6)
        with torch.no_grad():
            self.linear.weight.copy_(torch.linspace(-0.5, 0.5, 48).reshape(6, 8))
            self.linear.bias.copy_(torch.linspace(0.0, 0.1, 6))

    def forward(self, pose, action):
        return self.linear(torch.cat([pose, action], -1))


def _forward_model():
    from tensordict.nn import TensorDictModule

    return TensorDictModule(_LinearForwardModel(), in_keys=["polyflap_pose", "action"], out_keys=["pose_pred"])


def test_forward_mode_scores_f_of_s_t_and_a_t_against_s_t_plus_1():
    module = _forward_model()
    transform = PredictionErrorReward(module, mode="forward", target_key="polyflap_pose", prediction_key="pose_pred",
                                      units="physical", state_specs={})
    td = _rollout(transform)
    r = td["next", "intrinsic_reward"][:, 0]
    with torch.no_grad():
        want = (module.module(td["polyflap_pose"], td["action"]) - td["next", "polyflap_pose"]).pow(2).sum(-1)
    torch.testing.assert_close(r, want, atol=1e-6, rtol=1e-5)
    assert r[0].item() > 0  # the first step is scored too
    relabelled = transform.forward(td.clone())["next", "intrinsic_reward"]
    torch.testing.assert_close(relabelled, td["next", "intrinsic_reward"], atol=1e-6, rtol=1e-5)


def test_forward_mode_carries_a_recurrent_models_state(pushes):
    keys = {"motor_key": "motor_command", "effector_key": "effector_pose", "polyflap_key": "polyflap_pose"}
    model = LSTMWorldModel(generator=torch.Generator().manual_seed(1), **keys)
    model.fit_normalization(pushes)  # read at the root: the step's input s_t
    td = _rollout(PredictionErrorReward(model, mode="forward"))
    with torch.no_grad():
        pred = model(td.select("motor_command", "effector_pose", "polyflap_pose", "is_init").clone())["next", "polyflap_pose_pred"]
    want = ((pred - td["next", "polyflap_pose"]) / model.features.polyflap_scale).pow(2).sum(-1)
    torch.testing.assert_close(td["next", "intrinsic_reward"][:, 0], want, atol=1e-5, rtol=1e-5)


def test_added_rewards_keep_the_extrinsic_reward_under_its_key(model):
    from torchrl.envs import RewardScaling

    iac = _theta_iac()
    for error in (1.0, 0.5, 0.2):
        iac.update(torch.tensor([math.pi / 2]), torch.zeros(1, 1), error)
    env = TransformedEnv(make_push_env(), Compose(
        RewardScaling(loc=1.0, scale=1.0),  # an extrinsic reward of 1 per step
        PredictionErrorReward(model, add_to_reward=True, scale=0.25),
        LearningProgressReward(iac, command_fn=_theta, add_to_reward=True, scale=2.0, reward_key="progress_reward"),
    ))
    check_env_specs(env)
    td = env.rollout(T, HoldCommand(_action(0)))
    nxt = td["next"]
    assert torch.equal(nxt["extrinsic_reward"], torch.ones(T, 1))
    assert nxt["progress_reward"][0].item() > 0 and nxt["intrinsic_reward"][1].item() > 0
    torch.testing.assert_close(nxt["reward"], 1 + 0.25 * nxt["intrinsic_reward"] + 2.0 * nxt["progress_reward"])
    plain = _rollout(PredictionErrorReward(model, add_to_reward=False))
    assert "extrinsic_reward" not in plain["next"].keys()


# ---------------------------------------------------------------- bad arguments


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"units": "metres"}, "units"),
        ({"scale": float("nan")}, "scale"),
        ({"scale": "1"}, "scale"),
        ({"add_to_reward": 1}, "add_to_reward"),
        ({"normalize": "yes"}, "normalize"),
        ({"normalize": True, "reward_clip": 0.0}, "reward_clip"),
        ({"normalize": True, "reward_clip": float("inf")}, "reward_clip"),
        ({"normalize": True, "reward_clip": "5"}, "reward_clip"),
        ({"update_stats": None}, "update_stats"),
        ({"reward_key": ""}, "reward_key"),
        ({"reward_key": "reward"}, "reward_key"),
        ({"target_key": ("next", "polyflap_pose")}, "target_key"),
        ({"target_key": 3}, "target_key"),
        ({"state_key": None}, "state_key"),
        ({"state_specs": {"h": 3}}, "state_specs"),
        ({"feature_block": 1}, "feature_block"),
        ({"mode": "next"}, "mode"),
        ({"add_to_reward": True, "extrinsic_key": "intrinsic_reward"}, "extrinsic_key"),
        ({"extrinsic_key": ""}, "extrinsic_key"),
    ],
)
def test_prediction_error_bad_arguments(model, kwargs, name):
    with pytest.raises(ValueError, match=name):
        PredictionErrorReward(model, **kwargs)


def test_prediction_error_bad_model():
    with pytest.raises(ValueError, match="model"):
        PredictionErrorReward("not a model")
    plain = torch.nn.Linear(2, 2)
    with pytest.raises(ValueError, match="target_key"):
        PredictionErrorReward(plain)
    with pytest.raises(ValueError, match="units"):
        PredictionErrorReward(plain, target_key="polyflap_pose", prediction_key="pred", state_specs={})
    with pytest.raises(ValueError, match="state_specs"):
        PredictionErrorReward(plain, target_key="polyflap_pose", prediction_key="pred", units="physical")


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"command_fn": 3}, "command_fn"),
        ({"empty_reward": float("inf")}, "empty_reward"),
        ({"command_key": ()}, "command_key"),
        ({"scale": None}, "scale"),
    ],
)
def test_learning_progress_bad_arguments(kwargs, name):
    with pytest.raises(ValueError, match=name):
        LearningProgressReward(_theta_iac(), **kwargs)


def test_learning_progress_bad_iac():
    with pytest.raises(ValueError, match="iac"):
        LearningProgressReward(object())


# ---------------------------------------------------------------- misconfiguration and states


@pytest.mark.parametrize("make, key", [
    (lambda model: PredictionErrorReward(model, target_key="polyflap_posse", units="physical", prediction_key="p",
                                         state_specs={}), "polyflap_posse"),
    (lambda model: PredictionErrorReward(model, add_to_reward=True, env_reward_key="bonus"), "bonus"),
    (lambda model: LearningProgressReward(_theta_iac(), command_key=("next", "motor_comand")), "motor_comand"),
    (lambda model: LearningProgressReward(_theta_iac(), command_key="chosen_command"), "chosen_command"),
])
def test_a_key_the_env_lacks_fails_when_the_transform_is_attached(model, make, key):
    with pytest.raises(ValueError, match=f"{key}.*(not an observation|not a reward|not an entry).*it has") as err:
        TransformedEnv(make_push_env(), make(model))
    assert "polyflap_pose" in str(err.value) or "reward" in str(err.value)
    env = make_push_env()
    with pytest.raises(ValueError, match=key):  # inside a Compose, checked once the Compose is attached
        TransformedEnv(env, Compose(make(model)))


def test_keys_the_env_has_attach_and_a_root_command_key_may_be_an_action(model):
    env = TransformedEnv(make_push_env(), LearningProgressReward(_theta_iac(), command_key="action",
                                                                 command_fn=lambda a: a[-1:].double() * 0 + 1.5))
    assert env.rollout(2, HoldCommand(_action(0)))["next", "intrinsic_reward"].shape == (2, 1)


def _normalized(model, **kwargs) -> PredictionErrorReward:
    return PredictionErrorReward(model, normalize=True, **kwargs)


@pytest.mark.parametrize("entry, value, match", [
    ("reward_var", float("nan"), "reward_var must be a finite number >= 0, got nan"),
    ("reward_mean", float("inf"), "reward_mean must be a finite number, got inf"),
    ("reward_var", -1.0, "reward_var must be a finite number >= 0"),
    ("reward_count", 2.5, "reward_count must be a finite number, a whole number >= 0"),
    ("reward_count", torch.ones(3), "reward_count must be a scalar tensor"),
])
def test_a_state_with_bad_statistics_is_refused_and_the_old_one_kept(model, entry, value, match):
    t = _normalized(model)
    good = {k: v.clone() for k, v in t.state_dict().items() if isinstance(v, torch.Tensor)}
    state = t.state_dict()
    state[entry] = value if isinstance(value, torch.Tensor) else torch.tensor(value)
    with pytest.raises(ValueError, match=match):
        t.load_state_dict(state)
    assert all(torch.equal(v, t.state_dict()[k]) for k, v in good.items())


def test_a_state_loads_only_into_a_transform_of_the_same_settings(model):
    src = _normalized(model)
    src.reward_mean.fill_(0.3), src.reward_var.fill_(2.0), src.reward_count.fill_(10)
    same = _normalized(model)
    same.load_state_dict(src.state_dict())
    assert float(same.reward_var) == 2.0 and float(same.reward_count) == 10
    for other, named in ((PredictionErrorReward(model), "normalize=True, here False"),
                         (_normalized(model, units="physical"), "units='normalized', here 'physical'")):
        before = other.reward_var.clone()
        with pytest.raises(ValueError, match=f"other settings.*{named}"):
            other.load_state_dict(src.state_dict())
        assert torch.equal(other.reward_var, before)
