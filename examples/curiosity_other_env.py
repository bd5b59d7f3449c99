"""The active loop (IAC, per-region buffers and world models) on an environment that is not the push.

``DriftOrNoiseEnv`` is a small TorchRL environment of its own: a command
c = [u, v] in [-1, 1]^2 is held for an episode of ``T`` steps. Where u < 0 the
state follows x_{t+1} = 0.8 x_t + 0.5 v (learnable); where u >= 0 it is fresh
uniform noise in [-1, 1] at every step (unlearnable). The script runs
:class:`curio.intrinsic.RegionLearner` with a :class:`~curio.intrinsic.BoxCommandSpace`
over c, driven by :class:`~curio.intrinsic.CuriosityPolicy` in a
``torchrl.collectors.Collector``, and prints, per window of episodes, the
share of commands in the learnable half and the mean prediction error of each
half, then the regions it grew and the held-out error of its models.

Run: ``PYTHONPATH=$PWD python examples/curiosity_other_env.py [--episodes 240] [--seed 0]``.
No MuJoCo scene and no push code is used (``curio.envs`` is never imported).
"""

from __future__ import annotations

import argparse
import logging

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase, InitTracker, TransformedEnv

from curio.intrinsic import BoxCommandSpace, CuriosityPolicy, LearnerOptions, RegionLearner
from curio.world_models import FeatureLayout, LSTMWorldModel, TrainConfig

COMMAND_KEY = ("next", "command")
STATE_KEY = ("next", "state")
DRIVE_KEY = ("next", "drive")


class DriftOrNoiseEnv(EnvBase):
    """A command [u, v] held for an episode; the state drifts by v where u < 0 and is noise where u >= 0.

    Observations: ``state`` x_t [1], ``drive`` (v where u < 0, else 0) [1] and
    ``command`` (the action, recorded) [2]. Episodes end after ``episode_steps`` steps.

    Args:
        episode_steps: the episode length T.
        seed: seed of the noise.
    """

    def __init__(self, episode_steps: int = 12, seed: int = 0) -> None:
        super().__init__(batch_size=torch.Size([]))
        self.episode_steps = episode_steps
        self.action_spec = Bounded(-1.0, 1.0, shape=(2,), dtype=torch.float32)
        self.observation_spec = Composite(state=Unbounded((1,)), drive=Unbounded((1,)), command=Unbounded((2,)))
        self.reward_spec = Unbounded((1,))
        self.noise = torch.Generator().manual_seed(seed)
        self._t, self._x = 0, torch.zeros(1)

    def _reset(self, tensordict: TensorDictBase | None) -> TensorDictBase:
        self._t, self._x = 0, torch.zeros(1)
        return TensorDict(state=self._x.clone(), drive=torch.zeros(1), command=torch.zeros(2),
                          done=torch.zeros(1, dtype=torch.bool), terminated=torch.zeros(1, dtype=torch.bool),
                          truncated=torch.zeros(1, dtype=torch.bool))

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        u, v = tensordict.get("action").float().unbind(-1)
        if u < 0:
            drive = v.reshape(1)
            self._x = 0.8 * self._x + 0.5 * drive
        else:
            drive = torch.zeros(1)
            self._x = 2 * torch.rand(1, generator=self.noise) - 1
        self._t += 1
        done = torch.tensor([self._t >= self.episode_steps])
        return TensorDict(state=self._x.clone(), drive=drive, command=tensordict.get("action").float().clone(),
                          reward=torch.zeros(1), done=done, terminated=torch.zeros(1, dtype=torch.bool), truncated=done)

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self.noise.manual_seed(seed)


class HoldAction(TensorDictModuleBase):
    """A policy that writes one fixed action at every step."""

    def __init__(self, action: torch.Tensor) -> None:
        super().__init__()
        self.action = action
        self.in_keys, self.out_keys = [], ["action"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict.set("action", self.action.clone())


def make_learner(env: EnvBase, episode_steps: int, seed: int, kappa: int) -> RegionLearner:
    """The region learner over the env's command box, its world model fitted to 16 random episodes."""
    space = BoxCommandSpace([-1.0, -1.0], [1.0, 1.0])
    model = LSTMWorldModel(layout=FeatureLayout(motor_dim=2, effector_dim=1, polyflap_dim=1),
                           motor_key=COMMAND_KEY, effector_key=DRIVE_KEY, polyflap_key=STATE_KEY,
                           out_key=("next", "state_pred"), generator=torch.Generator().manual_seed(seed))
    g = torch.Generator().manual_seed(seed + 1)
    probes = []
    for c in space.sampler(16, g):
        probes.append(env.rollout(episode_steps, HoldAction(space.action(c))))
    model.fit_normalization(torch.stack(probes))
    return RegionLearner(model, space, LearnerOptions(kappa=kappa, updates_per_push=4, batch_size=8),
                         TrainConfig(lr=0.01), seed=seed, command_key=COMMAND_KEY, outcome_keys=[STATE_KEY],
                         target_key=STATE_KEY, episode_steps=episode_steps)


def run(episodes: int = 240, seed: int = 0, episode_steps: int = 12, kappa: int = 20, window: int = 40) -> dict:
    """Runs the loop and returns its summary (also what the script prints)."""
    torch.manual_seed(seed)  # torchrl's collector draws nothing here; kept for safety of user code
    env = TransformedEnv(DriftOrNoiseEnv(episode_steps, seed=seed), InitTracker())
    learner = make_learner(env, episode_steps, seed, kappa)
    collector = Collector(env, CuriosityPolicy(learner), frames_per_batch=episode_steps,
                          total_frames=episodes * episode_steps)
    try:
        for batch in collector:
            learner.observe(batch.reshape(-1).exclude("collector"))
    finally:
        collector.shutdown()
    rows = []
    hist = learner.history
    for start in range(0, len(hist), window):
        chunk = hist[start:start + window]
        learn = [h for h in chunk if h["command"][0] < 0]
        noise = [h for h in chunk if h["command"][0] >= 0]
        mean = lambda hs: sum(h["error"] for h in hs) / len(hs) if hs else float("nan")  # noqa: E731
        rows.append({"episodes": f"{start + 1}-{start + len(chunk)}", "learnable_share": len(learn) / len(chunk),
                     "error_learnable": mean(learn), "error_unlearnable": mean(noise)})
    # held out: fresh episodes in each half, scored by the region models
    test_env = DriftOrNoiseEnv(episode_steps, seed=seed + 1000)
    g = torch.Generator().manual_seed(seed + 2000)
    held_out = {}
    ensemble = learner.ensemble()
    for name, lo, hi in (("learnable", -1.0, 0.0), ("unlearnable", 0.0, 1.0)):
        r = torch.rand(32, 2, generator=g)
        cs = torch.stack([lo + (hi - lo) * r[:, 0], 2 * r[:, 1] - 1], dim=-1)
        eps = torch.stack([test_env.rollout(episode_steps, HoldAction(c.float())) for c in cs])
        held_out[name] = ensemble.evaluate(eps)
    regions = [{"id": r.id, "low": [round(float(x), 3) for x in r.low], "high": [round(float(x), 3) for x in r.high],
                "n": len(learner.buffers[r.id])} for r in learner.iac.regions]
    return {"windows": rows, "regions": regions, "held_out": held_out, "splits": len(learner.iac.events)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=240)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("-v", "--verbose", action="store_true", help="show torchrl's INFO lines")
    args = parser.parse_args()
    logging.getLogger("torchrl").setLevel(logging.INFO if args.verbose else logging.WARNING)
    out = run(args.episodes, args.seed)
    print("episodes   learnable share   error (u<0)   error (u>=0)")
    for r in out["windows"]:
        print(f"{r['episodes']:>9}   {r['learnable_share']:15.2f}   {r['error_learnable']:11.4f}   {r['error_unlearnable']:12.4f}")
    print(f"{out['splits']} splits; leaf regions (box over [u, v], pushes held):")
    for r in out["regions"]:
        print(f"  region {r['id']:>2}: u in [{r['low'][0]:6.3f}, {r['high'][0]:6.3f}], "
              f"v in [{r['low'][1]:6.3f}, {r['high'][1]:6.3f}], {r['n']} episodes")
    for name, ev in out["held_out"].items():
        print(f"held-out {name:>11} episodes: Avg SSE {ev['avg_sse']:.4f}, one-step RMSE {ev['rmse']:.4f} (state units)")


if __name__ == "__main__":
    main()
