"""Intrinsic rewards as TorchRL transforms: prediction error and learning progress.

Two :class:`torchrl.envs.Transform` s, in the manner of torchrl's
``RNDTransform``, that write an intrinsic reward into the ``"next"``
tensordict of every environment step:

* :class:`PredictionErrorReward`: the squared error of a world model's
  one-step prediction of an observation (curiosity as prediction error,
  Pathak et al. 2017; the error signal of Roa & Kruijff's world model).
* :class:`LearningProgressReward`: the learning progress of the region of
  command space that the episode's command falls in, read from an
  :class:`~curio.intrinsic.IAC` interest model (Oudeyer et al. 2007).

Both compose with any TorchRL environment whose observations they read (here
the pushing task of :func:`curio.envs.make_push_env`), declare the reward
entry in the reward spec, and can add ``scale * intrinsic`` to the
environment's own reward.

References:
    S. Roa, G.-J. M. Kruijff, "Offline and active gradient-based learning
    strategies in a pushing scenario" (the world model and the active loop).
    D. Pathak, P. Agrawal, A. A. Efros, T. Darrell, "Curiosity-driven
    exploration by self-supervised prediction", ICML 2017.
    P.-Y. Oudeyer, F. Kaplan, V. V. Hafner, "Intrinsic motivation systems for
    autonomous mental development", IEEE Trans. Evol. Comput. 11(2), 2007.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any, Literal

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor, nn
from torchrl.data import Categorical, Composite, TensorSpec, Unbounded
from torchrl.envs import EnvBase
from torchrl.envs.transforms import Transform
from torchrl.modules import set_recurrent_mode

from curio._checks import is_real
from curio.intrinsic._iac import EMPTY_REGION_SCORE

__all__ = ["PredictionErrorReward", "LearningProgressReward"]

Units = Literal["normalized", "physical"]
Mode = Literal["held", "forward"]


def _as_key(key: Any, name: str) -> NestedKey:
    if isinstance(key, str) and key:
        return key
    if isinstance(key, tuple) and key and all(isinstance(k, str) and k for k in key):
        return key[0] if len(key) == 1 else key
    raise ValueError(f"{name} must be a non-empty str or tuple of str (a tensordict key), got {key!r}")


def _as_tuple(key: NestedKey) -> tuple[str, ...]:
    return (key,) if isinstance(key, str) else tuple(key)


def _keys(spec: Composite) -> list[str]:
    return sorted(str(k) for k in spec.keys(True, True))


def _check_scale(scale: Any) -> float:
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not math.isfinite(scale):
        raise ValueError(f"scale must be a finite number, got {scale!r}")
    return float(scale)


def _check_bool(value: Any, name: str) -> bool:
    if not isinstance(value, bool):
        raise ValueError(f"{name} must be a bool, got {value!r}")
    return value


class _IntrinsicReward(Transform):
    """Shared part: the reward entry, its spec and the optional addition to the env's reward."""

    def __init__(
        self,
        in_keys: list[NestedKey],
        reward_key: NestedKey,
        add_to_reward: bool,
        scale: float,
        env_reward_key: NestedKey,
        extrinsic_key: NestedKey | None = "extrinsic_reward",
    ) -> None:
        reward_key = _as_key(reward_key, "reward_key")
        self.extrinsic_key = None if extrinsic_key is None else _as_key(extrinsic_key, "extrinsic_key")
        out_keys = [reward_key] if self.extrinsic_key is None or not add_to_reward else [reward_key, self.extrinsic_key]
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        self.reward_key = reward_key
        self.add_to_reward = _check_bool(add_to_reward, "add_to_reward")
        self.scale = _check_scale(scale)
        self.env_reward_key = _as_key(env_reward_key, "env_reward_key")
        if _as_tuple(self.env_reward_key) == _as_tuple(reward_key):
            raise ValueError(f"reward_key must differ from env_reward_key, both are {reward_key!r}")
        if self.extrinsic_key is not None and _as_tuple(self.extrinsic_key) in (_as_tuple(reward_key), _as_tuple(self.env_reward_key)):
            raise ValueError(f"extrinsic_key must differ from reward_key and env_reward_key, got {self.extrinsic_key!r}")

    def set_container(self, container: Transform | EnvBase) -> None:
        """Attach to ``container``; once the environment before this transform is known, check the keys read from it.

        Raises:
            ValueError: the environment has no entry at a key this transform reads (the message names the key
                and the entries it has).
        """
        super().set_container(container)
        parent = self.parent
        if parent is not None:
            self._check_env(parent)

    def _check_env(self, env: EnvBase) -> None:
        if self.add_to_reward and self.env_reward_key not in env.full_reward_spec.keys(True, True):
            raise ValueError(f"env_reward_key {self.env_reward_key!r} is not a reward of the environment "
                             f"(add_to_reward=True); it has {_keys(env.full_reward_spec)}")

    def _write_reward(self, next_tensordict: TensorDictBase, intrinsic: Tensor) -> None:
        next_tensordict.set(self.reward_key, intrinsic)
        if self.add_to_reward:
            reward = next_tensordict.get(self.env_reward_key, None)
            if reward is None:
                raise ValueError(f"add_to_reward=True but the step holds no env_reward_key {self.env_reward_key!r} entry")
            if self.extrinsic_key is not None and next_tensordict.get(self.extrinsic_key, None) is None:
                # the environment's own reward, kept before any intrinsic reward is added (the first transform's copy stays)
                next_tensordict.set(self.extrinsic_key, reward.clone())
            next_tensordict.set(self.env_reward_key, reward + self.scale * intrinsic.to(reward.dtype).reshape(reward.shape))

    def transform_reward_spec(self, reward_spec: Composite) -> Composite:
        shape: tuple[int, ...] = (*reward_spec.shape, 1)
        device = reward_spec.device
        if self.env_reward_key in reward_spec.keys(True, True):
            ref = reward_spec[self.env_reward_key]
            shape, device = tuple(ref.shape), ref.device
            if self.add_to_reward and self.extrinsic_key is not None and self.extrinsic_key not in reward_spec.keys(True, True):
                reward_spec[self.extrinsic_key] = ref.clone()
        reward_spec[self.reward_key] = Unbounded(shape=shape, device=device, dtype=torch.float32)
        return reward_spec


class PredictionErrorReward(_IntrinsicReward):
    r"""Intrinsic reward: the squared error of a world model's one-step prediction.

    Curiosity as prediction error (Pathak et al., 2017; Oudeyer et al., 2007,
    call it the "error maximisation" drive): at each environment step the
    prediction that the world model made at the previous step is compared with
    the observation just received, and

    .. math::

        r^{int}_t = \sum_d \left(\hat p_{t,d} - p_{t,d}\right)^2

    (summed over the predicted entries, by default in the model's normalised
    units, the units of the training loss and of the SSE in Roa & Kruijff's
    evaluation) is written to ``("next", reward_key)`` with shape
    ``[*batch, 1]``. The first step of an episode gets 0 (no prediction yet).
    The transform then runs the model one step, in step mode and under
    ``torch.no_grad()``, to predict the next observation, and carries that
    prediction and the model's recurrent state to the next step as
    environment state (under ``state_key``; declared in the observation and
    state specs like a :class:`~torchrl.envs.TensorDictPrimer`, so no separate
    primer is needed and they survive ``step_mdp``). A reset zeroes the carried
    state of the sub-environments it resets.

    The world model is any TensorDict module that, in step mode
    (:func:`torchrl.modules.set_recurrent_mode` ``(False)``), reads the current
    observation under ``("next", ...)`` keys, ``"is_init"`` and its recurrent
    state at the root, and writes its prediction of the *next* observation
    under ``prediction_key`` and its next recurrent state under ``("next",
    key)``: by default a :class:`curio.world_models.LSTMWorldModel` (predicting
    the polyflap pose of the pushing task). Its recurrent state keys and
    shapes come from ``model.make_tensordict_primer()`` (as for torchrl's
    ``LSTMModule``) or from ``state_specs``. The transform never trains the
    model: its owner does (e.g. :class:`curio.world_models.WorldModelTrainer`
    on collected trajectories), and the reward follows the model as it learns.
    Offline, :meth:`forward` recomputes the rewards of stored trajectories
    with the current model.

    Args:
        model: the world model (see above).
        target_key: the observation the model predicts, read from the step's
            ``"next"`` tensordict. Default: the model's ``polyflap_key``
            without its ``"next"`` (``"polyflap_pose"``).
        prediction_key: where the model writes its prediction (a key of its
            output). Default: the model's ``out_key``.
        reward_key: where the intrinsic reward is written (under ``"next"``).
        units: ``"normalized"`` (the model's feature normalisation,
            ``model.features.normalize(feature_block, x)``) or ``"physical"``
            (metres / radians, as observed).
        feature_block: the block of ``model.features`` the target belongs to.
        add_to_reward: also add ``scale * intrinsic`` to ``env_reward_key``.
        scale: the factor of that addition.
        env_reward_key: the environment's reward.
        extrinsic_key: with ``add_to_reward``, where the environment's own
            reward is kept (under ``"next"``) before the addition (None: not
            kept). Of several transforms that add to the reward, the first one's copy stays.
        mode: ``"held"`` (above: the model reads the observation just received
            and its prediction of the one after is scored at the next step,
            right where the action is held through the episode, as the push's
            command) or ``"forward"`` (the forward model of ICM and of
            torchrl's RND recipe, for an agent that acts at every step: the
            model reads the step's input, the observation ``s_t`` and action
            ``a_t`` at the root, and its prediction of ``s_{t+1}`` is scored
            at once against ``("next", target_key)``: every step is rewarded,
            the first included; the recurrent state is carried as in ``"held"``).
        normalize: divide the intrinsic reward by the running standard
            deviation of the rewards seen so far (RND's reward normalisation;
            no mean is subtracted, so a perfect prediction and the first step
            still give 0). The running mean, variance and count are buffers
            (``reward_mean``, ``reward_var``, ``reward_count``: in
            ``state_dict()``), updated at every step while ``update_stats``.
            Until two rewards have been counted the variance is not defined
            and the reward is returned undivided. The first rewards of a run
            are divided by the spread of a few alike rewards (those of one
            push), so they can be large: clip them (``reward_clip``), or fit
            the statistics on warm-up pushes and freeze them.
        reward_clip: with ``normalize``, clip the divided reward to
            ``[-reward_clip, reward_clip]`` (torchrl's ``RNDTransform`` clips
            at 5); None (default): no clip. A float > 0.
        update_stats: update the running statistics (set the attribute to
            ``False`` to freeze them, e.g. for evaluation). Not tied to
            ``nn.Module.training``: a ``TransformedEnv`` puts its transforms
            in eval mode when they are attached.
        state_key: the root of the carried state: ``(state_key,
            "prediction")``, ``(state_key, "has_prediction")`` and the model's
            recurrent state keys below it.
        state_specs: the model's recurrent state keys and their unbatched
            specs, when the model has no ``make_tensordict_primer()``;
            ``{}`` for a model without state.
        is_init_key: the episode-start flag the model reads (written by
            :class:`~torchrl.envs.InitTracker`); when missing, the transform
            passes ``True`` at steps without a carried prediction.

    ``state_dict()`` holds the running statistics, the model's state and the
    transform's settings (target, prediction and state keys, units, feature
    block, ``normalize``); :meth:`load_state_dict` refuses a state of a
    transform with other settings, or statistics that are not finite (a
    variance or count < 0, a count that is not whole), before anything is
    copied.

    Raises:
        ValueError: a malformed argument (the message names it); when the
            transform is attached to an environment (``TransformedEnv``,
            ``append_transform``), a ``target_key`` that is not one of its
            observations, or with ``add_to_reward`` an ``env_reward_key``
            that is not one of its rewards.

    Examples:
        >>> import torch
        >>> from torchrl.envs import TransformedEnv, check_env_specs
        >>> from curio.envs import make_push_env, command_to_action, HoldCommand
        >>> from curio.world_models import LSTMWorldModel
        >>> from curio.intrinsic import PredictionErrorReward
        >>> env = make_push_env()
        >>> push = env.rollout(91, HoldCommand(command_to_action(5, 90.0)))
        >>> model = LSTMWorldModel(generator=torch.Generator().manual_seed(0))
        >>> model.fit_normalization(push.unsqueeze(0))
        >>> env = TransformedEnv(env, PredictionErrorReward(model))
        >>> check_env_specs(env)
        >>> td = env.rollout(91, HoldCommand(command_to_action(5, 90.0)))
        >>> r = td["next", "intrinsic_reward"]
        >>> r.shape, float(r[0]), bool((r[1:] > 0).all())
        (torch.Size([91, 1]), 0.0, True)
    """

    def __init__(
        self,
        model: nn.Module,
        *,
        target_key: NestedKey | None = None,
        prediction_key: NestedKey | None = None,
        reward_key: NestedKey = "intrinsic_reward",
        units: Units = "normalized",
        feature_block: str = "polyflap",
        add_to_reward: bool = False,
        scale: float = 1.0,
        env_reward_key: NestedKey = "reward",
        extrinsic_key: NestedKey | None = "extrinsic_reward",
        mode: Mode = "held",
        normalize: bool = False,
        reward_clip: float | None = None,
        update_stats: bool = True,
        state_key: NestedKey = "world_model_state",
        state_specs: Mapping[NestedKey, TensorSpec] | None = None,
        is_init_key: NestedKey = "is_init",
    ) -> None:
        if not isinstance(model, nn.Module) or not callable(model):
            raise ValueError(f"model must be a TensorDict module (an nn.Module), got {type(model).__name__}")
        if target_key is None:
            default = getattr(model, "polyflap_key", None)
            if default is None:
                raise ValueError("target_key must be given for a model without a polyflap_key attribute")
            default = _as_tuple(default)
            target_key = default[1:] if default[0] == "next" and len(default) > 1 else default
        target_key = _as_key(target_key, "target_key")
        if _as_tuple(target_key)[0] == "next":
            raise ValueError(f"target_key is read from the step's 'next' tensordict: give it without 'next', got {target_key!r}")
        if prediction_key is None:
            prediction_key = getattr(model, "out_key", None)
            if prediction_key is None:
                raise ValueError("prediction_key must be given for a model without an out_key attribute")
        self.prediction_key = _as_key(prediction_key, "prediction_key")
        super().__init__([target_key], reward_key, add_to_reward, scale, env_reward_key, extrinsic_key)
        self.target_key = target_key
        if mode not in ("held", "forward"):
            raise ValueError(f"mode must be 'held' or 'forward', got {mode!r}")
        self.mode = mode
        if units not in ("normalized", "physical"):
            raise ValueError(f"units must be 'normalized' or 'physical', got {units!r}")
        if units == "normalized":
            features = getattr(model, "features", None)
            if not callable(getattr(features, "normalize", None)):
                raise ValueError(
                    "units='normalized' needs a model with features.normalize(block, x) (an LSTMWorldModel); "
                    "pass units='physical' for this model"
                )
        if not isinstance(feature_block, str):
            raise ValueError(f"feature_block must be a str, got {feature_block!r}")
        self.units = units
        self.feature_block = feature_block
        self.normalize = _check_bool(normalize, "normalize")
        if reward_clip is not None and (not is_real(reward_clip) or not math.isfinite(reward_clip) or reward_clip <= 0):
            raise ValueError(f"reward_clip must be None or a finite number > 0, got {reward_clip!r}")
        self.reward_clip = None if reward_clip is None else float(reward_clip)
        self.update_stats = _check_bool(update_stats, "update_stats")
        self.state_key = _as_key(state_key, "state_key")
        self.is_init_key = _as_key(is_init_key, "is_init_key")
        self.model = model
        self._model_state_specs = self._collect_state_specs(model, state_specs)
        self.register_buffer("reward_mean", torch.zeros(()))
        self.register_buffer("reward_var", torch.ones(()))
        self.register_buffer("reward_count", torch.zeros(()))
        self._carried: Composite | None = None

    def _check_env(self, env: EnvBase) -> None:
        super()._check_env(env)
        if self.target_key not in env.full_observation_spec.keys(True, True):
            raise ValueError(f"target_key {self.target_key!r} is not an observation of the environment; it has "
                             f"{_keys(env.full_observation_spec)}")

    # ------------------------------------------------------------------ state
    _STATS = ("reward_mean", "reward_var", "reward_count")

    def _options(self) -> dict[str, Any]:
        """The settings a saved state belongs to (what the running statistics and the carried state mean)."""
        return {"target_key": list(_as_tuple(self.target_key)), "prediction_key": list(_as_tuple(self.prediction_key)),
                "units": self.units, "feature_block": self.feature_block, "normalize": self.normalize,
                "state_key": list(_as_tuple(self.state_key))}

    def get_extra_state(self) -> dict[str, Any]:
        """The transform's settings, saved in ``state_dict()`` so that a state only loads into a transform like it."""
        return self._options()

    def set_extra_state(self, state: Any) -> None:
        """Refuse (ValueError naming the settings) the state of a transform with other settings."""
        own = self._options()
        if not isinstance(state, dict) or set(state) != set(own):
            raise ValueError(f"PredictionErrorReward.load_state_dict: the state's settings must be a dict of {sorted(own)}, "
                             f"got {str(state)[:200]}")
        other = {k: state[k] for k in own if state[k] != own[k]}
        if other:
            raise ValueError(f"PredictionErrorReward.load_state_dict: the state is of a transform with other settings "
                             f"({', '.join(f'{k}={v!r}, here {own[k]!r}' for k, v in other.items())})")

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                              error_msgs) -> None:
        """Check the settings and running statistics before anything is copied (finite, a variance and a count >= 0,
        a whole count)."""
        extra = prefix + "_extra_state"  # where nn.Module keeps get_extra_state()
        if extra in state_dict:
            self.set_extra_state(state_dict[extra])
        for name in self._STATS:
            value = state_dict.get(prefix + name)
            if value is None:
                continue
            if not isinstance(value, Tensor) or value.shape != () or not (value.is_floating_point() or value.dtype == torch.int64):
                raise ValueError(f"PredictionErrorReward.load_state_dict: {prefix + name} must be a scalar tensor, got "
                                 f"{type(value).__name__} {tuple(getattr(value, 'shape', ()))}")
            v = float(value)
            if not math.isfinite(v) or (name != "reward_mean" and v < 0) or (name == "reward_count" and v != int(v)):
                what = "a finite number" + ({"reward_var": " >= 0", "reward_count": ", a whole number >= 0"}.get(name, ""))
                raise ValueError(f"PredictionErrorReward.load_state_dict: {prefix + name} must be {what}, got {v}")
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs)

    @staticmethod
    def _collect_state_specs(model: nn.Module, state_specs: Mapping[NestedKey, TensorSpec] | None) -> dict[NestedKey, TensorSpec]:
        if state_specs is not None:
            if not isinstance(state_specs, Mapping):
                raise ValueError(f"state_specs must be a mapping key -> TensorSpec, got {type(state_specs).__name__}")
            out = {}
            for key, spec in state_specs.items():
                if not isinstance(spec, TensorSpec):
                    raise ValueError(f"state_specs[{key!r}] must be a TensorSpec, got {type(spec).__name__}")
                out[_as_key(key, "state_specs key")] = spec
            return out
        make_primer = getattr(model, "make_tensordict_primer", None)
        if make_primer is None:
            raise ValueError("state_specs must be given for a model without make_tensordict_primer() ({} if it has no state)")
        primers = make_primer().primers
        return {key: primers[key] for key in primers.keys(True, True)}

    def _state_leaf(self, model_key: NestedKey) -> NestedKey:
        return (*_as_tuple(self.state_key), *_as_tuple(model_key))

    def _make_carried_spec(self, batch: torch.Size, device: torch.device | None) -> Composite:
        parent = self.parent
        if parent is None:
            raise RuntimeError("PredictionErrorReward needs a parent environment (use it in a TransformedEnv)")
        target_spec = parent.full_observation_spec[self.target_key]
        dim = target_spec.shape[len(batch):]
        spec = Composite(shape=batch, device=device)
        spec[self._state_leaf("prediction")] = Unbounded(shape=(*batch, *dim), dtype=target_spec.dtype, device=device)
        spec[self._state_leaf("has_prediction")] = Categorical(2, shape=(*batch, 1), dtype=torch.bool, device=device)
        for key, s in self._model_state_specs.items():
            spec[self._state_leaf(key)] = Unbounded(shape=(*batch, *s.shape), dtype=s.dtype, device=device)
        return spec

    def _carried_spec(self, batch: torch.Size, device: torch.device | None) -> Composite:
        if self._carried is None or self._carried.shape != batch:
            self._carried = self._make_carried_spec(batch, device)
        return self._carried

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        carried = self._carried_spec(observation_spec.shape, observation_spec.device)
        observation_spec.update(carried.clone())
        return observation_spec

    def transform_state_spec(self, state_spec: Composite) -> Composite:
        carried = self._carried_spec(state_spec.shape, state_spec.device)
        state_spec.update(carried.clone())
        return state_spec

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        if input_spec.get("full_state_spec", None) is None:
            input_spec["full_state_spec"] = Composite(shape=input_spec.shape, device=input_spec.device)
        return super().transform_input_spec(input_spec)

    def _reset(self, tensordict: TensorDictBase | None, tensordict_reset: TensorDictBase) -> TensorDictBase:
        batch = tensordict_reset.batch_size
        carried = self._carried_spec(batch, tensordict_reset.device)
        mask = None
        if tensordict is not None:
            reset_keys = self.parent.reset_keys if self.parent is not None else ["_reset"]
            flag = tensordict.get(reset_keys[0], None) if reset_keys else None
            if flag is not None:
                mask = flag.reshape(*batch, -1).any(-1)
        for key in carried.keys(True, True):
            zero = carried[key].zero()
            prev = None if tensordict is None or mask is None else tensordict.get(key, None)
            if prev is not None and not bool(mask.all()):
                m = mask.reshape(*batch, *([1] * (zero.dim() - len(batch))))
                zero = torch.where(m, zero, prev)
            tensordict_reset.set(key, zero)
        return tensordict_reset

    # ------------------------------------------------------------------ reward
    def _units(self, x: Tensor) -> Tensor:
        if self.units == "normalized":
            return self.model.features.normalize(self.feature_block, x)
        return x

    def squared_error(self, prediction: Tensor, target: Tensor) -> Tensor:
        """``sum_d (prediction - target)^2`` in this transform's units, ``[*batch, 1]``."""
        return (self._units(prediction) - self._units(target)).pow(2).sum(-1, keepdim=True)

    def _normalize_reward(self, intrinsic: Tensor, valid: Tensor) -> Tensor:
        if not self.normalize:
            return intrinsic
        if self.update_stats:
            x = intrinsic[valid].float().reshape(-1)
            if x.numel():
                n = float(x.numel())
                batch_mean, batch_var = x.mean(), x.var(unbiased=False)
                count = self.reward_count
                total = count + n
                delta = batch_mean - self.reward_mean
                m2 = self.reward_var * count + batch_var * n + delta.pow(2) * count * n / total
                self.reward_mean.copy_(self.reward_mean + delta * n / total)
                self.reward_var.copy_(m2 / total)
                self.reward_count.copy_(total)
        if float(self.reward_count) < 2:  # the variance of one reward is not defined (it reads 0)
            return intrinsic
        out = intrinsic / self.reward_var.clamp_min(1e-8).sqrt().to(intrinsic.dtype)
        return out if self.reward_clip is None else out.clamp(-self.reward_clip, self.reward_clip)

    def _model_input(self, root: TensorDictBase, next_tensordict: TensorDictBase, state: Mapping[NestedKey, Tensor],
                     has_prediction: Tensor) -> TensorDictBase:
        td = root.exclude("next", self.state_key)
        for key, value in state.items():
            td.set(key, value)
        if self.is_init_key not in td.keys(True, True):
            td.set(self.is_init_key, ~has_prediction.reshape(*root.batch_size, 1))
        td.set("next", next_tensordict.exclude(self.state_key).copy())
        return td

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        batch = next_tensordict.batch_size
        target = next_tensordict.get(self.target_key)
        prediction = tensordict.get(self._state_leaf("prediction"), None)
        has = tensordict.get(self._state_leaf("has_prediction"), None)
        if has is None or prediction is None:
            has = torch.zeros(*batch, 1, dtype=torch.bool, device=target.device)
        if self.mode == "forward":
            return self._forward_step(tensordict, next_tensordict, target, has)
        with torch.no_grad():
            if prediction is None:
                intrinsic = torch.zeros(*batch, 1, dtype=torch.float32, device=target.device)
            else:
                err = self.squared_error(prediction.to(target.dtype), target).float()
                intrinsic = torch.where(has, err, torch.zeros_like(err))
            intrinsic = self._normalize_reward(intrinsic, has.reshape(intrinsic.shape))
            state = {}
            for key, spec in self._model_state_specs.items():
                value = tensordict.get(self._state_leaf(key), None)
                if value is None:
                    value = torch.zeros(*batch, *spec.shape, dtype=spec.dtype, device=target.device)
                state[key] = value
            td_in = self._model_input(tensordict, next_tensordict, state, has)
            with set_recurrent_mode(False):
                td_out = self.model(td_in)
            if td_out is None:
                td_out = td_in
            new_prediction = td_out.get(self.prediction_key)
            new_state = {key: td_out.get(("next", *_as_tuple(key))) for key in self._model_state_specs}
        self._write_reward(next_tensordict, intrinsic)
        next_tensordict.set(self._state_leaf("prediction"), new_prediction.reshape(target.shape).to(target.dtype))
        next_tensordict.set(self._state_leaf("has_prediction"), torch.ones(*batch, 1, dtype=torch.bool, device=target.device))
        for key, value in new_state.items():
            next_tensordict.set(self._state_leaf(key), value.reshape(*batch, *self._model_state_specs[key].shape))
        return next_tensordict

    def _carried_model_state(self, tensordict: TensorDictBase, batch: torch.Size, device: torch.device) -> dict[NestedKey, Tensor]:
        state = {}
        for key, spec in self._model_state_specs.items():
            value = tensordict.get(self._state_leaf(key), None)
            if value is None:
                value = torch.zeros(*batch, *spec.shape, dtype=spec.dtype, device=device)
            state[key] = value
        return state

    def _forward_step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase, target: Tensor,
                      has: Tensor) -> TensorDictBase:
        """``mode="forward"``: the model's prediction of ``s_{t+1}`` from the step's input, scored at once."""
        batch = next_tensordict.batch_size
        with torch.no_grad():
            state = self._carried_model_state(tensordict, batch, target.device)
            td_in = tensordict.exclude("next", self.state_key)
            for key, value in state.items():
                td_in.set(key, value)
            if self.is_init_key not in td_in.keys(True, True):
                td_in.set(self.is_init_key, ~has.reshape(*batch, 1))
            with set_recurrent_mode(False):
                td_out = self.model(td_in)
            if td_out is None:
                td_out = td_in
            prediction = td_out.get(self.prediction_key).reshape(target.shape).to(target.dtype)
            intrinsic = self.squared_error(prediction, target).float()
            intrinsic = self._normalize_reward(intrinsic, torch.ones_like(intrinsic, dtype=torch.bool))
            new_state = {key: td_out.get(("next", *_as_tuple(key))) for key in self._model_state_specs}
        self._write_reward(next_tensordict, intrinsic)
        next_tensordict.set(self._state_leaf("prediction"), prediction)
        next_tensordict.set(self._state_leaf("has_prediction"), torch.ones(*batch, 1, dtype=torch.bool, device=target.device))
        for key, value in new_state.items():
            next_tensordict.set(self._state_leaf(key), value.reshape(*batch, *self._model_state_specs[key].shape))
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Recomputes the intrinsic reward of stored trajectories ``[..., T]`` with the current model.

        Runs the model in recurrent mode over the trajectories (which must start
        at an episode start; ``is_init`` marks the starts) and writes
        ``("next", reward_key)``: at step ``t`` the squared error of the
        prediction made at ``t - 1`` against ``("next", target_key)`` at
        ``t``, 0 where an episode starts, as the environment transform gives
        (the running statistics are used, not updated; ``add_to_reward`` applies).
        With ``mode="forward"``: at step ``t`` the squared error of the
        prediction made from step ``t``'s input against ``("next", target_key)``.
        """
        if tensordict.batch_dims < 1:
            raise ValueError("PredictionErrorReward.forward needs trajectories with a time dimension [..., T]")
        target = tensordict.get(("next", *_as_tuple(self.target_key)))
        with torch.no_grad():
            td_in = tensordict.exclude(self.state_key).copy()
            td_in.set("next", tensordict.get("next").exclude(self.state_key).copy())
            for key in self._model_state_specs:
                td_in.pop(key, None)
            with set_recurrent_mode(True):
                td_out = self.model(td_in)
            if td_out is None:
                td_out = td_in
            prediction = td_out.get(self.prediction_key)
            if self.mode == "forward":
                intrinsic = self.squared_error(prediction.reshape(target.shape).to(target.dtype), target).float()
            else:
                err = self.squared_error(prediction[..., :-1, :], target[..., 1:, :]).float()
                intrinsic = torch.cat([torch.zeros_like(err[..., :1, :]), err], -2)
                is_init = tensordict.get(self.is_init_key, None)
                if is_init is not None:
                    intrinsic = torch.where(is_init.reshape(intrinsic.shape), torch.zeros_like(intrinsic), intrinsic)
            if self.normalize and float(self.reward_count) > 0:
                intrinsic = intrinsic / self.reward_var.clamp_min(1e-8).sqrt()
        self._write_reward(tensordict.get("next"), intrinsic)
        return tensordict

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(model={type(self.model).__name__}, mode={self.mode!r}, target_key={self.target_key!r}, "
            f"reward_key={self.reward_key!r}, units={self.units!r}, normalize={self.normalize}, "
            f"add_to_reward={self.add_to_reward}, scale={self.scale})"
        )


class LearningProgressReward(_IntrinsicReward):
    """Intrinsic reward: the learning progress of the region of the episode's command.

    Oudeyer et al.'s Intelligent Adaptive Curiosity rewards the learner by its
    *learning progress*: the decrease of the smoothed prediction error of the
    region of command space it acts in (Roa & Kruijff's Algorithm 2 chooses
    commands by it). At each step this transform reads the command from
    ``command_key``, maps it to the interest model's command space with
    ``command_fn`` and writes

        ``iac.interest(iac.region_of(command_fn(command)))``

    (shape ``[*batch, 1]``) to ``("next", reward_key)``. The reward is constant
    along an episode as long as the interest model is not updated, and it
    changes when it is: the transform only reads the interest model; its owner
    keeps updating it (``iac.update(command, outcome, error)`` after each
    episode, with the world model's error on it), so the reward follows the
    learning progress. A region that holds no sample yet scores
    :data:`~curio.intrinsic.EMPTY_REGION_SCORE` (-1e5) in ``interest`` (a
    ranking sentinel, not a progress); it is rewarded ``empty_reward``
    instead. Nothing is written at reset (rewards live under ``"next"``), and
    a step for which ``command_fn`` returns ``None`` (no command yet) gets 0.

    Args:
        iac: the interest model: an :class:`~curio.intrinsic.IAC` (or any
            object with ``region_of(command) -> int`` and ``interest(region) ->
            float``).
        command_key: where the command is read: a ``("next", ...)`` key from
            the step's new observation, any other key from the step's input.
        command_fn: maps one command entry (e.g. a motor command ``[7]``) to a
            command of the interest model's space, a tensor ``[d]`` (or
            ``None``: reward 0). Default: identity.
        reward_key: where the intrinsic reward is written (under ``"next"``).
        empty_reward: the reward of a region without samples (``None``: the
            interest model's own score).
        add_to_reward: also add ``scale * intrinsic`` to ``env_reward_key``.
        scale: the factor of that addition.
        env_reward_key: the environment's reward.
        extrinsic_key: with ``add_to_reward``, where the environment's own
            reward is kept (under ``"next"``) before the addition (None: not
            kept). Of several transforms that add to the reward, the first one's copy stays.

    Raises:
        ValueError: a malformed argument (the message names it); when the
            transform is attached to an environment, a ``command_key`` that
            is none of its observations (a ``("next", ...)`` key) or step
            inputs (observations, state or action), or with ``add_to_reward``
            an ``env_reward_key`` that is none of its rewards; at a step, a
            command that ``command_fn`` maps outside the interest model's box.

    Examples:
        >>> import math, torch
        >>> from torchrl.envs import TransformedEnv
        >>> from curio.envs import make_push_env, command_to_action, HoldCommand
        >>> from curio.intrinsic import IAC
        >>> from curio.intrinsic import LearningProgressReward
        >>> iac = IAC(torch.tensor([math.pi / 3]), torch.tensor([2 * math.pi / 3]), kappa=4, tau=1, theta=2, seed=0)
        >>> theta = lambda m: m[-1:].double()  # the push direction, the last entry of m
        >>> env = TransformedEnv(make_push_env(), LearningProgressReward(iac, command_fn=theta))
        >>> policy = HoldCommand(command_to_action(5, 90.0))
        >>> float(env.rollout(91, policy)["next", "intrinsic_reward"].abs().max())  # no sample yet
        0.0
        >>> for error in (1.0, 0.5, 0.2):
        ...     _ = iac.update(torch.tensor([math.pi / 2]), torch.zeros(1, 1), error)
        >>> r = env.rollout(91, policy)["next", "intrinsic_reward"]
        >>> round(float(r[0]), 4), round(iac.interest(iac.region_of(torch.tensor([math.pi / 2]))), 4)
        (0.4, 0.4)
    """

    def __init__(
        self,
        iac: Any,
        *,
        command_key: NestedKey = ("next", "motor_command"),
        command_fn: Callable[[Tensor], Tensor | None] | None = None,
        reward_key: NestedKey = "intrinsic_reward",
        empty_reward: float | None = 0.0,
        add_to_reward: bool = False,
        scale: float = 1.0,
        env_reward_key: NestedKey = "reward",
        extrinsic_key: NestedKey | None = "extrinsic_reward",
    ) -> None:
        if not (callable(getattr(iac, "region_of", None)) and callable(getattr(iac, "interest", None))):
            raise ValueError(f"iac must be an interest model with region_of() and interest() (an IAC), got {type(iac).__name__}")
        command_key = _as_key(command_key, "command_key")
        if command_fn is not None and not callable(command_fn):
            raise ValueError(f"command_fn must be None or a callable Tensor -> Tensor [d], got {type(command_fn).__name__}")
        if empty_reward is not None and (
            isinstance(empty_reward, bool) or not isinstance(empty_reward, (int, float)) or not math.isfinite(empty_reward)
        ):
            raise ValueError(f"empty_reward must be None or a finite number, got {empty_reward!r}")
        super().__init__([command_key], reward_key, add_to_reward, scale, env_reward_key, extrinsic_key)
        self.iac = iac
        self.command_key = command_key
        self.command_fn = command_fn
        self.empty_reward = None if empty_reward is None else float(empty_reward)

    def _check_env(self, env: EnvBase) -> None:
        super()._check_env(env)
        key = _as_tuple(self.command_key)
        if key[0] == "next":
            inner = key[1] if len(key) == 2 else key[1:]
            if inner not in env.full_observation_spec.keys(True, True):
                raise ValueError(f"command_key {self.command_key!r} is not an observation of the environment; it has "
                                 f"{_keys(env.full_observation_spec)} (under 'next')")
            return
        specs = (env.full_observation_spec, env.full_state_spec, env.full_action_spec)
        if not any(self.command_key in spec.keys(True, True) for spec in specs):
            raise ValueError(f"command_key {self.command_key!r} is not an entry of the environment's step input; it has "
                             f"{sorted(set().union(*map(_keys, specs)))}")

    def _interest_of(self, command: Tensor) -> float:
        c = command if self.command_fn is None else self.command_fn(command)
        if c is None:
            return 0.0
        try:
            region = self.iac.region_of(c)
        except ValueError as exc:
            raise ValueError(f"command_fn must map {self.command_key!r} into the interest model's box: {exc}") from exc
        score = float(self.iac.interest(region))
        if self.empty_reward is not None and score == EMPTY_REGION_SCORE:
            return self.empty_reward
        return score

    def intrinsic_reward(self, command: Tensor) -> Tensor:
        """The reward ``[*batch, 1]`` (float32) of commands ``[*batch, k]``."""
        flat = command.detach().reshape(-1, command.shape[-1]).cpu()
        values = [self._interest_of(row) for row in flat]
        return torch.tensor(values, dtype=torch.float32, device=command.device).reshape(*command.shape[:-1], 1)

    def _command_in(self, tensordict: TensorDictBase, key: NestedKey, where: str) -> Tensor:
        command = tensordict.get(key, None)
        if command is None:
            raise ValueError(f"command_key {self.command_key!r} is not in {where}")
        return command

    def _read_command(self, tensordict: TensorDictBase | None, next_tensordict: TensorDictBase) -> Tensor:
        key = _as_tuple(self.command_key)
        if key[0] == "next":
            return self._command_in(next_tensordict, key[1:] if len(key) > 2 else key[1], "the step's new observation")
        if tensordict is None:
            raise ValueError(f"command_key {self.command_key!r} is read from the step's input, which is missing")
        return self._command_in(tensordict, self.command_key, "the step's input")

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        command = self._read_command(tensordict, next_tensordict)
        self._write_reward(next_tensordict, self.intrinsic_reward(command))
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes the current reward into stored steps or trajectories (``("next", reward_key)``)."""
        command = self._command_in(tensordict, self.command_key, "the tensordict")
        self._write_reward(tensordict.get("next"), self.intrinsic_reward(command))
        return tensordict

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(iac={type(self.iac).__name__}, command_key={self.command_key!r}, "
            f"reward_key={self.reward_key!r}, add_to_reward={self.add_to_reward}, scale={self.scale})"
        )

