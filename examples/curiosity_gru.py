"""The active loop on the push with a world model curio never saw: a GRU over the push's keys.

``GRUWorldModel`` is a TensorDict module of this script's own: it reads the
motor command, the effector pose and the polyflap pose of each step, runs a
``torch.nn.GRU`` over the standardised features and predicts the next polyflap
pose as the current one plus a learnt change. It implements what
:class:`curio.intrinsic.RegionLearner` asks of a region model
(:class:`curio.intrinsic.WorldModel`: ``in_keys``, ``out_keys``, ``clone()``,
``loss(batch)``, ``sequence_errors(batch)``), so the learner grows one GRU per
region, and :meth:`~curio.intrinsic.RegionLearner.ensemble` routes held-out
pushes to them. The script prints the loop's errors by window, the regions it
grew, and the held-out error of the untrained GRU and of the region GRUs.

Run: ``PYTHONPATH=$PWD python examples/curiosity_gru.py [--pushes 60] [--method iac] [--seed 0]``.
"""

from __future__ import annotations

import argparse
import copy

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

from curio.envs import EPISODE_STEPS, MOTOR_KEY, OUTCOME_KEYS, TARGET_KEY, HoldCommand, PushCommandSpace, make_push_env
from curio.experiments import push_region_learner
from curio.intrinsic import CuriosityPolicy, LearnerOptions, RegionEnsemble, interest_from_spec

EFFECTOR_KEY, POLYFLAP_KEY = OUTCOME_KEYS
PREDICTION_KEY = ("next", "gru_polyflap_pose")


class GRUWorldModel(TensorDictModuleBase):
    """Predicts the next polyflap pose of each step of pushes ``[N, T]`` with a GRU.

    Args:
        pushes: pushes ``[N, T]`` the features are standardised on.
        hidden_size: the GRU's hidden units.
        seed: seed of the initial weights.
    """

    def __init__(self, pushes: TensorDictBase, hidden_size: int = 16, seed: int = 0) -> None:
        super().__init__()
        self.in_keys, self.out_keys = [MOTOR_KEY, EFFECTOR_KEY, POLYFLAP_KEY], [PREDICTION_KEY]
        x = self._features(pushes).flatten(0, 1)
        pose = pushes.get(POLYFLAP_KEY).flatten(0, 1)
        self.register_buffer("mean", x.mean(0))
        self.register_buffer("std", x.std(0).clamp_min(1e-6))
        self.register_buffer("pose_std", pose.std(0).clamp_min(1e-6))
        with torch.random.fork_rng():
            torch.manual_seed(seed)
            self.gru = nn.GRU(x.shape[-1], hidden_size, batch_first=True)
            self.head = nn.Linear(hidden_size, pose.shape[-1])

    def _features(self, batch: TensorDictBase) -> torch.Tensor:
        return torch.cat([batch.get(k).float() for k in self.in_keys], -1)

    def _predict(self, batch: TensorDictBase) -> torch.Tensor:
        hidden, _ = self.gru((self._features(batch) - self.mean) / self.std)
        return batch.get(POLYFLAP_KEY).float() + self.head(hidden) * self.pose_std

    def _scaled_errors(self, batch: TensorDictBase) -> torch.Tensor:
        """Prediction minus truth of steps 1..T-1, in units of the poses' spread ``[N, T-1, 6]``."""
        return (self._predict(batch)[:, :-1] - batch.get(POLYFLAP_KEY)[:, 1:].float()) / self.pose_std

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(PREDICTION_KEY, self._predict(tensordict))
        return tensordict

    def clone(self) -> GRUWorldModel:
        return copy.deepcopy(self)

    def loss(self, batch: TensorDictBase) -> torch.Tensor:
        return self._scaled_errors(batch).pow(2).mean()

    def sequence_errors(self, batch: TensorDictBase) -> torch.Tensor:
        return 0.5 * self._scaled_errors(batch).pow(2).sum(-1).mean(-1)


def _pushes(env, space: PushCommandSpace, n: int, seed: int) -> TensorDictBase:
    commands = space.sampler(n, torch.Generator().manual_seed(seed))
    return torch.stack([env.rollout(EPISODE_STEPS, HoldCommand(space.action(c))) for c in commands])


def run(pushes: int = 60, method: str = "iac", seed: int = 0, kappa: int = 10, window: int = 20,
        updates_per_push: int = 4, held_out: int = 24) -> dict:
    """Runs the loop and returns its summary (also what the script prints)."""
    env, space = make_push_env(), PushCommandSpace()
    model = GRUWorldModel(_pushes(env, space, 8, seed + 1), seed=seed)
    learner = push_region_learner(env, model, seed=seed, interest=interest_from_spec(method),
                                  options=LearnerOptions(kappa=kappa, updates_per_push=updates_per_push, batch_size=4))
    policy = CuriosityPolicy(learner)
    for _ in range(pushes):
        learner.observe(env.rollout(EPISODE_STEPS, policy))
    errors = [h["error"] for h in learner.history]
    windows = [sum(errors[i:i + window]) / len(errors[i:i + window]) for i in range(0, len(errors), window)]
    held = _pushes(env, space, held_out, seed + 2)
    untrained = RegionEnsemble({0: model}, lambda c: torch.zeros(len(c), dtype=torch.long), MOTOR_KEY, TARGET_KEY)
    ensemble = learner.ensemble()
    return {"windows": windows, "regions": [r.id for r in learner.partition.regions],
            "held_out_untrained": untrained.evaluate(held), "held_out": ensemble.evaluate(held),
            "members": sorted({type(m).__name__ for m in ensemble.members.values()})}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pushes", type=int, default=60)
    parser.add_argument("--method", default="iac", help="an interest-model spec (e.g. iac_esf, uniform(partition=iac))")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    out = run(args.pushes, args.method, args.seed)
    print("mean loop error by window of 20 pushes:", " ".join(f"{e:.3f}" for e in out["windows"]))
    print(f"{len(out['regions'])} regions, one {', '.join(out['members'])} each")
    for name in ("held_out_untrained", "held_out"):
        ev = out[name]
        print(f"{name:>18}: Avg SSE {ev['avg_sse']:.4f}, position {ev['position_mm']:.2f} mm, angle {ev['angle_deg']:.2f} deg")


if __name__ == "__main__":
    main()
