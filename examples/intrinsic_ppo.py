"""curio's prediction-error reward driving a TorchRL PPO agent, against torchrl's RND and no intrinsic reward.

A PPO agent (``torchrl.objectives.ClipPPOLoss``, GAE, a ``Collector``) learns
dm_control's sparse-reward ``cartpole/swingup_sparse`` with, beside the
task's reward, ``--beta`` times one of:

- ``curio``: :class:`curio.intrinsic.PredictionErrorReward` in its
  forward-model mode: the error of a small forward model ``f(s_t, a_t)``
  against ``s_{t+1}`` (trained on every batch, as ICM's), normalised by its
  running spread and clipped at 5;
- ``rnd``: torchrl's ``RNDTransform`` (its predictor trained by ``RNDLoss``);
- ``none``: the task's reward alone.

Each seed and method trains from its own stream of the seed. The learning
curve is the task's (extrinsic) reward per step of each batch; the final
return is the mean of the last quarter of the batches times the episode
length. Curves with 95 % bootstrap bands over seeds go to OUT/intrinsic_ppo.png,
the numbers to OUT/intrinsic_ppo.json and OUT/intrinsic_ppo.csv.

    PYTHONPATH=$PWD python examples/intrinsic_ppo.py --out runs/intrinsic_ppo
    PYTHONPATH=$PWD python examples/intrinsic_ppo.py --seeds 2 --frames 400 --out /tmp/ppo
"""

from __future__ import annotations

import os

if "MUJOCO_GL" not in os.environ and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ["MUJOCO_GL"] = "egl"  # headless: dm_control would otherwise try GLFW

import argparse
import csv
import dataclasses
import io
import sys
import time
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

METHODS = ("curio", "rnd", "none")


@dataclasses.dataclass
class PPOComparisonOptions:
    """What the comparison runs.

    Attributes:
        seeds: seeds per method.
        frames: environment steps per run.
        frames_per_batch: steps per collected batch (one PPO update each).
        episode_steps: steps per episode.
        beta: weight of the intrinsic reward.
        ppo_epochs: passes over each batch.
        minibatch: steps per PPO minibatch.
        lr: Adam's learning rate (policy, value, the intrinsic predictors).
        hidden: units of each hidden layer.
        out: the output folder.
        progress: show a progress bar.
    """

    seeds: int = 5
    frames: int = 50_000
    frames_per_batch: int = 1000
    episode_steps: int = 500
    beta: float = 0.1
    ppo_epochs: int = 4
    minibatch: int = 250
    lr: float = 3e-4
    hidden: int = 64
    out: str = "intrinsic_ppo"
    progress: bool = True


def _seed_of(seed: int, use: str) -> int:
    from curio.seeds import stream_seed

    return stream_seed(seed, use, bits=32)


def _mlp(n_in: int, n_out: int, hidden: int) -> torch.nn.Module:
    return torch.nn.Sequential(torch.nn.Linear(n_in, hidden), torch.nn.Tanh(), torch.nn.Linear(hidden, hidden),
                               torch.nn.Tanh(), torch.nn.Linear(hidden, n_out))


class _ForwardModel(torch.nn.Module):
    """f(s_t, a_t): the next observation."""

    def __init__(self, n_obs: int, n_act: int, hidden: int) -> None:
        super().__init__()
        self.net = _mlp(n_obs + n_act, n_obs, hidden)

    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return observation + self.net(torch.cat([observation, action.to(observation.dtype)], -1))


def _base_env(opts: PPOComparisonOptions, seed: int):
    from torchrl.envs import CatTensors, Compose, DMControlEnv, DoubleToFloat, InitTracker, StepCounter, TransformedEnv

    env = DMControlEnv("cartpole", "swingup_sparse")
    keys = [k for k in env.observation_spec.keys() if k != "pixels"]
    env = TransformedEnv(env, Compose(CatTensors(keys, "observation", del_keys=True), DoubleToFloat(),
                                      StepCounter(opts.episode_steps), InitTracker()))
    env.set_seed(_seed_of(seed, "environment"))
    return env


def run_one(method: str, seed: int, opts: PPOComparisonOptions) -> dict[str, list[float]]:
    """Trains one agent; returns its per-batch extrinsic reward per step and intrinsic reward per step."""
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torchrl.collectors import Collector
    from torchrl.envs.transforms import RNDTransform
    from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator
    from torchrl.objectives import ClipPPOLoss, RNDLoss
    from torchrl.objectives.value import GAE

    from curio.intrinsic import PredictionErrorReward

    torch.manual_seed(_seed_of(seed, f"{method} networks"))
    env = _base_env(opts, seed)
    n_obs = env.observation_spec["observation"].shape[-1]
    n_act = env.action_spec.shape[-1]
    intrinsic_params: list[torch.nn.Parameter] = []
    fit_intrinsic = None
    if method == "curio":
        forward_model = TensorDictModule(_ForwardModel(n_obs, n_act, opts.hidden), in_keys=["observation", "action"],
                                         out_keys=["observation_pred"])
        env.append_transform(PredictionErrorReward(forward_model, mode="forward", target_key="observation",
                                                   prediction_key="observation_pred", units="physical", state_specs={},
                                                   normalize=True, reward_clip=5.0))
        intrinsic_params = list(forward_model.parameters())

        def fit_intrinsic(batch):
            pred = forward_model.module(batch["observation"], batch["action"])
            return (pred - batch["next", "observation"]).pow(2).sum(-1).mean()
    elif method == "rnd":
        target, predictor = _mlp(n_obs, 32, opts.hidden), _mlp(n_obs, 32, opts.hidden)
        rnd = RNDTransform(target, predictor, in_keys=["observation"], out_keys=["intrinsic_reward"])
        env.append_transform(rnd)
        rnd_loss = RNDLoss(predictor, target, obs_rms=None)
        intrinsic_params = list(predictor.parameters())

        def fit_intrinsic(batch):
            rnd_loss.obs_rms = rnd.obs_rms  # the transform's running statistics (made at its first step)
            return rnd_loss(batch)["loss_predictor"]
    elif method != "none":
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")

    actor_net = torch.nn.Sequential(_mlp(n_obs, 2 * n_act, opts.hidden), NormalParamExtractor())
    actor = ProbabilisticActor(TensorDictModule(actor_net, in_keys=["observation"], out_keys=["loc", "scale"]),
                               spec=env.action_spec, in_keys=["loc", "scale"], distribution_class=TanhNormal,
                               distribution_kwargs={"low": env.action_spec.space.low, "high": env.action_spec.space.high},
                               return_log_prob=True)
    critic = ValueOperator(_mlp(n_obs, 1, opts.hidden), in_keys=["observation"])
    loss = ClipPPOLoss(actor, critic, entropy_coeff=1e-3, normalize_advantage=True)
    loss.set_keys(reward="total_reward")
    gae = GAE(gamma=0.99, lmbda=0.95, value_network=critic, average_gae=False)
    gae.set_keys(reward="total_reward")
    optim = torch.optim.Adam(list(loss.parameters()) + intrinsic_params, lr=opts.lr)
    collector = Collector(env, actor, frames_per_batch=opts.frames_per_batch, total_frames=opts.frames)
    extrinsic, intrinsic = [], []
    for batch in collector:
        batch = batch.reshape(-1)
        reward = batch["next", "reward"]
        bonus = batch["next", "intrinsic_reward"] if method != "none" else torch.zeros_like(reward)
        batch["next", "total_reward"] = reward + opts.beta * bonus.reshape(reward.shape)
        extrinsic.append(float(reward.mean()))
        intrinsic.append(float(bonus.mean()))
        with torch.no_grad():
            gae(batch)
        for _ in range(opts.ppo_epochs):
            perm = torch.randperm(len(batch))
            for lo in range(0, len(batch), opts.minibatch):
                mb = batch[perm[lo: lo + opts.minibatch]]
                out = loss(mb)
                total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
                if fit_intrinsic is not None:
                    total = total + fit_intrinsic(mb)
                optim.zero_grad()
                total.backward()
                torch.nn.utils.clip_grad_norm_(list(loss.parameters()) + intrinsic_params, 1.0)
                optim.step()
        collector.update_policy_weights_()
    collector.shutdown()
    env.close()
    return {"extrinsic_per_step": extrinsic, "intrinsic_per_step": intrinsic}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    for f in dataclasses.fields(PPOComparisonOptions):
        default = getattr(PPOComparisonOptions, f.name)
        if f.name == "progress":
            p.add_argument("--no-progress", dest="progress", action="store_false")
        else:
            p.add_argument("--" + f.name.replace("_", "-"), type=type(default), default=default)
    opts = PPOComparisonOptions(**vars(p.parse_args(argv)))
    for name in ("seeds", "frames", "frames_per_batch", "episode_steps", "ppo_epochs", "minibatch", "hidden"):
        if getattr(opts, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be a positive int")
    if opts.frames < opts.frames_per_batch:
        p.error("--frames must be at least --frames-per-batch")

    from torchrl.collectors import bootstrap_estimate
    from matplotlib.figure import Figure

    from curio._io import atomic_write_bytes, atomic_write_json, atomic_write_text

    t0 = time.perf_counter()
    runs = {m: [] for m in METHODS}
    jobs = [(m, s) for s in range(opts.seeds) for m in METHODS]
    for m, s in tqdm(jobs, desc="runs", disable=not opts.progress):
        runs[m].append(run_one(m, s, opts))
    wall = time.perf_counter() - t0

    gen = torch.Generator().manual_seed(_seed_of(0, "bootstrap"))
    result = {"format": "curio.intrinsic_ppo", "options": dataclasses.asdict(opts), "wall_seconds": wall, "methods": {}}
    rows = io.StringIO()
    w = csv.writer(rows)
    w.writerow(["method", "batch", "frames", "mean", "ci_low", "ci_high", *[f"seed_{s}" for s in range(opts.seeds)]])
    fig = Figure(figsize=(7, 4), layout="constrained")
    ax = fig.add_subplot()
    for m in METHODS:
        curves = torch.tensor([r["extrinsic_per_step"] for r in runs[m]], dtype=torch.float64)  # [seeds, batches]
        est = bootstrap_estimate(curves, dim=0, statistic="mean", generator=gen)
        quarter = max(1, curves.shape[1] // 4)
        final = bootstrap_estimate(curves[:, -quarter:].mean(1) * opts.episode_steps, statistic="mean", generator=gen)
        frames = [(i + 1) * opts.frames_per_batch for i in range(curves.shape[1])]
        result["methods"][m] = {
            "curve_mean": est["estimate"].tolist(), "curve_ci_low": est["ci_low"].tolist(),
            "curve_ci_high": est["ci_high"].tolist(), "frames": frames,
            "final_return": {k: float(final[k]) for k in ("estimate", "ci_low", "ci_high")},
            "final_return_per_seed": (curves[:, -quarter:].mean(1) * opts.episode_steps).tolist(),
            "intrinsic_per_step_mean": float(np.mean([np.mean(r["intrinsic_per_step"]) for r in runs[m]])),
        }
        for i, f in enumerate(frames):
            w.writerow([m, i, f, float(est["estimate"][i]), float(est["ci_low"][i]), float(est["ci_high"][i]),
                        *curves[:, i].tolist()])
        ax.plot(frames, est["estimate"] * opts.episode_steps, label=m)
        ax.fill_between(frames, est["ci_low"] * opts.episode_steps, est["ci_high"] * opts.episode_steps, alpha=0.2)
    ax.set_xlabel("environment steps")
    ax.set_ylabel(f"task return per {opts.episode_steps}-step episode")
    ax.set_title(f"PPO on cartpole/swingup_sparse, {opts.seeds} seeds (95 % bootstrap bands)")
    ax.legend()
    out = Path(opts.out)
    atomic_write_json(out / "intrinsic_ppo.json", result)
    atomic_write_text(out / "intrinsic_ppo.csv", rows.getvalue())
    buf = io.BytesIO()
    fig.savefig(buf, dpi=110, format="png")
    atomic_write_bytes(out / "intrinsic_ppo.png", buf.getvalue())
    for m in METHODS:
        fr = result["methods"][m]["final_return"]
        print(f"{m:<6} final return {fr['estimate']:8.2f} [{fr['ci_low']:.2f}, {fr['ci_high']:.2f}]  "
              f"intrinsic per step {result['methods'][m]['intrinsic_per_step_mean']:.4f}")
    print(f"{wall:.0f} s in all")
    return 0


if __name__ == "__main__":
    sys.exit(main())
