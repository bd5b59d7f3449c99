"""One loop of the curiosity experiment: a method's pushes from the offline machine, checkpointed and resumable,
its learning curve and metrics, and the checks of the files it writes."""

from __future__ import annotations

import copy
import logging
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from tqdm.auto import tqdm

from curio._checks import is_finite_number, is_int
from curio._tensorfile import load_tensors, save_tensors
from curio._threads import torch_threads
from curio.envs import (
    EPISODE_STEPS,
    OBSERVATION_KEYS,
    SECTORS,
    PushCommandSpace,
    PushSimulator,
    Scenario,
    load_dataset,
    make_push_env,
    push_task_of,
)
from curio.experiments._config import CuriosityConfig
from curio.experiments._data import _model_digest, push_positions
from curio.experiments._methods import (
    method_spec,
    interest_factory,
)
from curio.experiments._metrics import stream_logger
from curio.experiments._seeds import stream_seed
from curio.intrinsic import CuriosityPolicy, RegionLearner
from curio.world_models import (
    LSTMWorldModel,
    load_checkpoint,
    make_train_config,
)

log = logging.getLogger("curio")

_CKPT_KIND, _RESULT_KIND = "curio.curiosity_loop_checkpoint", "curio.curiosity_loop_result"

def _rng_state(rng: np.random.RandomState) -> dict[str, Any]:
    """A ``RandomState``'s state as tensors and numbers (for a checkpoint: no pickle)."""
    name, key, pos, has_gauss, cached = rng.get_state()
    return {"name": name, "key": torch.from_numpy(key.astype(np.int64)), "pos": int(pos), "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached)}


def _set_rng_state(rng: np.random.RandomState, state: Any, path: Path) -> None:
    try:
        key = state["key"]
        if not isinstance(key, torch.Tensor) or key.shape != (624,) or state["name"] != "MT19937":
            raise ValueError("not an MT19937 key of 624 words")
        rng.set_state((state["name"], key.numpy().astype(np.uint32), int(state["pos"]), int(state["has_gauss"]),
                       float(state["cached_gaussian"])))
    except (ValueError, TypeError, KeyError) as e:
        raise ValueError(f"{str(path)!r} is corrupt: its environment generator state does not load ({e})") from None


def _score(learner: RegionLearner, test: TensorDictBase | None) -> torch.Tensor:
    """The learner's ensemble's error on each held-out push [N_test] (empty without a held-out set)."""
    if test is None:
        return torch.zeros(0)
    return learner.ensemble().sequence_errors(test).detach().to("cpu", torch.float64)


class _PointLogger:
    """What a loop logs at each point of its curve (:mod:`curio.experiments._metrics`), to its own stream."""

    def __init__(self, logger: Any, scenario: Scenario, test: TensorDictBase | None) -> None:
        self.logger, self.scenario = logger, scenario
        self.masks: dict[str, torch.Tensor] = {}
        if test is not None and not scenario.is_paper:
            sectors = [scenario.sector(p) for p in push_positions(test)]
            self.masks = {s: torch.tensor([x == s for x in sectors]) for s in SECTORS if s in sectors}

    def __call__(self, done: int, learner: RegionLearner, scores: torch.Tensor | None) -> None:
        if self.logger is None:
            return
        if scores is not None and scores.numel():
            self.logger.log_scalar("heldout_avg_sse", float(scores.mean()), step=done)
            for s, mask in self.masks.items():
                self.logger.log_scalar(f"heldout_avg_sse/{s}", float(scores[mask].mean()), step=done)
        self.logger.log_scalar("regions", len(learner.models), step=done)
        if done and not self.scenario.is_paper:
            sectors = [self.scenario.sector(int(h["position"])) for h in learner.history]
            for s in SECTORS:
                self.logger.log_scalar(f"share/{s}", sectors.count(s) / len(sectors), step=done)


def _loop_env_seed(cfg: CuriosityConfig, method: str, seed: int) -> int | None:
    """The seed of a loop's environment: its scenario's draws (None in the paper's scenario, which draws nothing)."""
    return None if cfg.scenario == "paper" else stream_seed(seed, "environment", method, bits=32)


def _uniform_pushes(learner: RegionLearner, scenario: Any, rng: np.random.RandomState, done: int, total: int,
                    chunk: int) -> Iterator[TensorDictBase]:
    """The pushes ``done + 1 .. total`` of a loop whose commands do not depend on its pushes (uniform choice).

    Each run of pushes up to the next multiple of ``chunk`` (the checkpoints)
    is drawn ahead (:meth:`RegionLearner.next_commands`), perturbed by the
    scenario from ``rng`` in push order and simulated at once on the batch
    path, which gives the TorchRL environment's trajectories bit for bit: the
    same pushes as a ``Collector`` would make, without its per-step cost.
    """
    with PushSimulator() as sim:
        while done < total:
            n = min(chunk - done % chunk, total - done)
            actions = torch.stack([learner.space.action(c) for c in learner.next_commands(n)])
            batch = sim.rollout(actions, perturbations=sim.perturbations(actions, scenario, rng))
            for push in batch.unbind(0):
                yield push
            done += n


@torch_threads(1)  # one thread per loop (the loops run side by side), the caller's count restored after
def run_loop(
    model: LSTMWorldModel,
    cfg: CuriosityConfig,
    method: str,
    seed: int,
    folder: str | os.PathLike,
    *,
    d0: TensorDictBase | None = None,
    test: TensorDictBase | None = None,
    stop_after: int | None = None,
) -> dict[str, Any]:
    """Run (or resume) one loop of ``cfg.iterations`` pushes of a method.

    The learner's state, the environment's generator (the scenario's draws)
    and the pushes so far are checkpointed to ``folder/checkpoint.pt`` every
    ``cfg.checkpoint_every`` pushes; a call on a folder with a checkpoint
    continues from it (and logs so, at INFO, on the ``curio`` logger). At
    every point of :meth:`CuriosityConfig.curve_points` the machine (the learner's ensemble) is scored on ``test``: the learning
    curve. After the last push, :meth:`RegionLearner.consolidate` trains each
    region model on its region's pushes for ``cfg.consolidate_epochs`` epochs
    (a kill during it resumes from the last checkpoint, to the same result).
    The finished loop is saved to ``folder/result.pt`` (and returned from
    there on later calls).

    Args:
        model: the offline machine M_0.
        cfg: the experiment settings.
        method: an interest-model spec or an older method name (:func:`curio.experiments.method_spec`).
        seed: the loop's seed.
        folder: where its checkpoint and result go.
        d0: the offline data, replayed by the region models if ``cfg.replay_d0``.
        test: the held-out pushes of the learning curve (None: no curve).
        stop_after: stop (raise ``KeyboardInterrupt``) once this many pushes
            are done, as a kill would, without a final checkpoint (for tests).

    Returns:
        ``{"pushes": TensorDict [I, T], "learner": state_dict, "history": [...],
        "models_before_consolidation": {region: state_dict},
        "consolidation": {region: {"n", "before", "after", "best_epoch"}}, "consolidation_seconds": float,
        "curve": {"pushes": int64 [K], "heldout_sse": float64 [K, N_test]}}`` (the curve's
        errors before the consolidation; the consolidated machine's are the experiment's).
    """
    method_spec(method)  # a spec that resolves (the error names it and what is accepted)
    if not isinstance(model, LSTMWorldModel):
        raise TypeError(f"model must be an LSTMWorldModel, got {type(model).__name__}")
    if not isinstance(cfg, CuriosityConfig):
        raise TypeError(f"cfg must be a CuriosityConfig, got {type(cfg).__name__}")
    if not is_int(seed) or seed < 0:
        raise ValueError(f"seed must be an int >= 0, got {seed!r}")
    if stop_after is not None and (not is_int(stop_after) or stop_after < 1):
        raise ValueError(f"stop_after must be None or an int >= 1, got {stop_after!r}")
    if test is not None and (not isinstance(test, TensorDictBase) or test.batch_dims != 2):
        raise ValueError(f"test must be None or held-out pushes [N, T], got {type(test).__name__}")
    folder = Path(folder)
    result_path, ckpt_path = folder / "result.pt", folder / "checkpoint.pt"
    owner = {"run": cfg.digest(), "method": method, "seed": seed, "model": _model_digest(model),
             "test": None if test is None else int(test.batch_size[0])}
    if result_path.exists():
        return _read_loop_file(result_path, _RESULT_KIND, owner, cfg)
    space = PushCommandSpace()
    model = model.to(cfg.device)
    learner = RegionLearner(model, space, cfg.learner_options(method), make_train_config("default", lr=cfg.lr),
                            prior=d0, seed=stream_seed(seed, "learner", method), interest=interest_factory(method, cfg.scenario_spec(), cfg.floor))
    pushes: list[TensorDictBase] = []
    env_seed = _loop_env_seed(cfg, method, seed)
    # Uniform choice (the random baselines) draws its commands ahead and runs them on the batch path; the
    # interest-driven loops choose each push after the last, through a Collector driving the TorchRL env.
    batched = learner.iac.stateless_choice
    env = None
    if batched:
        rng = np.random.RandomState(0 if env_seed is None else env_seed)  # the env task's generator, as make_push_env seeds it
    else:
        env = make_push_env() if env_seed is None else make_push_env(scenario=cfg.scenario_spec(), seed=env_seed)
        rng = push_task_of(env).random
    points = cfg.curve_points()
    curve_at: list[int] = []
    curve: list[torch.Tensor] = []
    if ckpt_path.exists():
        ckpt = _read_loop_file(ckpt_path, _CKPT_KIND, owner, cfg)
        try:
            learner.load_state_dict(ckpt["learner"])
        except (ValueError, TypeError, KeyError, RuntimeError, AttributeError) as e:
            raise ValueError(f"{str(ckpt_path)!r} is corrupt: its learner state does not load ({type(e).__name__}: {e})") from None
        pushes = list(ckpt["pushes"].unbind(0))
        _set_rng_state(rng, ckpt["env_rng"], ckpt_path)
        curve_at, curve = ckpt["curve"]["pushes"].tolist(), list(ckpt["curve"]["heldout_sse"].unbind(0))
        if test is not None and curve_at != [p for p in points if p <= len(pushes)]:
            raise ValueError(f"{str(ckpt_path)!r} is corrupt: its curve points {curve_at} do not fit its {len(pushes)} pushes")
        log.info("%s seed %d resumes from checkpoint %s at %d of %d pushes", method, seed, ckpt_path, len(pushes),
                 cfg.iterations)
    metrics = _PointLogger(stream_logger(cfg.logger, folder / "metrics", f"{method}_seed{seed}",
                                         resumed_at=len(pushes) if ckpt_path.exists() else None),
                           cfg.scenario_spec(), test)
    if not ckpt_path.exists():
        if test is not None:
            curve_at, curve = [0], [_score(learner, test)]
        metrics(0, learner, curve[0] if curve else None)

    def curve_state() -> dict[str, torch.Tensor]:
        n_test = 0 if test is None else int(test.batch_size[0])
        return {"pushes": torch.tensor(curve_at, dtype=torch.int64),
                "heldout_sse": torch.stack(curve) if curve else torch.zeros(0, n_test, dtype=torch.float64)}

    remaining = cfg.iterations - len(pushes)
    if remaining > 0:
        collector = None
        if batched:
            stream = _uniform_pushes(learner, cfg.scenario_spec(), rng, len(pushes), cfg.iterations,
                                     cfg.checkpoint_every)
        else:
            collector = Collector(env, CuriosityPolicy(learner), frames_per_batch=EPISODE_STEPS,
                                  total_frames=EPISODE_STEPS * remaining)
            stream = (batch.reshape(-1).exclude("collector") for batch in collector)
        bar = tqdm(total=cfg.iterations, initial=len(pushes), desc=f"{method} seed {seed}", unit="push",
                   disable=not cfg.progress, leave=False)
        try:
            for push in stream:
                learner.observe(push)
                pushes.append(push.clone())
                bar.update(1)
                done = len(pushes)
                if done in points:
                    if test is not None:
                        curve_at.append(done)
                        curve.append(_score(learner, test))
                    metrics(done, learner, curve[-1] if test is not None else None)
                if done % cfg.checkpoint_every == 0 and done < cfg.iterations:
                    save_tensors(ckpt_path, {"owner": owner, "learner": learner.state_dict(), "pushes": torch.stack(pushes),
                                             "env_rng": _rng_state(rng), "curve": curve_state()}, kind=_CKPT_KIND)
                if stop_after is not None and done >= stop_after:
                    raise KeyboardInterrupt(f"stopped after {done} pushes")
        finally:
            bar.close()
            if collector is not None:
                collector.shutdown()
            else:
                stream.close()
    before = {k: copy.deepcopy(m.state_dict()) for k, m in learner.models.items()}
    learner.generator.manual_seed(stream_seed(seed, "consolidation", method))
    start = time.perf_counter()
    consolidation = learner.consolidate()
    result = {"pushes": torch.stack(pushes), "learner": learner.state_dict(), "history": learner.history,
              "models_before_consolidation": before, "consolidation": consolidation,
              "consolidation_seconds": time.perf_counter() - start, "curve": curve_state()}
    save_tensors(result_path, {"owner": owner, **result}, kind=_RESULT_KIND)
    ckpt_path.unlink(missing_ok=True)
    return result


def _read_loop_file(path: Path, kind: str, owner: dict[str, Any], cfg: CuriosityConfig) -> dict[str, Any]:
    """A loop's checkpoint or result, checked to be this loop's and well-formed (no pickle is ever read)."""
    try:
        state = load_tensors(path, kind=kind, finite=True)
    except ValueError as e:
        raise ValueError(f"cannot resume from {str(path)!r}: {e}") from None
    keys = {"owner", "learner", "pushes", "curve"} | ({"history", "models_before_consolidation", "consolidation",
                                                       "consolidation_seconds"} if kind == _RESULT_KIND else {"env_rng"})
    if not isinstance(state, dict) or set(state) != keys:
        raise ValueError(f"{str(path)!r} is corrupt: it holds {sorted(map(str, state)) if isinstance(state, dict) else type(state).__name__}")
    if state["owner"] != owner:
        raise ValueError(f"{str(path)!r} was written by another run (its settings, method, seed or offline model "
                         "differ), so it is not reused; remove it, or start the run in another folder")
    pushes = state["pushes"]
    if (not isinstance(pushes, TensorDictBase) or pushes.batch_dims != 2 or pushes.batch_size[1] != EPISODE_STEPS
            or not 1 <= pushes.batch_size[0] <= cfg.iterations):
        raise ValueError(f"{str(path)!r} is corrupt: its pushes are not [k <= {cfg.iterations}, {EPISODE_STEPS}]")
    if kind == _RESULT_KIND and pushes.batch_size[0] != cfg.iterations:
        raise ValueError(f"{str(path)!r} is corrupt: a finished loop holds {cfg.iterations} pushes, not {pushes.batch_size[0]}")
    if not isinstance(state["learner"], dict):
        raise ValueError(f"{str(path)!r} is corrupt: its learner state is not a dict")
    curve = state["curve"]
    n_test = owner["test"] or 0
    if (not isinstance(curve, dict) or set(curve) != {"pushes", "heldout_sse"}
            or not all(isinstance(v, torch.Tensor) for v in curve.values())
            or curve["pushes"].dtype != torch.int64 or curve["pushes"].ndim != 1
            or tuple(curve["heldout_sse"].shape) != (len(curve["pushes"]), n_test)
            or not bool(torch.isfinite(curve["heldout_sse"]).all())):
        raise ValueError(f"{str(path)!r} is corrupt: its curve is not {{pushes [K], heldout_sse [K, {n_test}]}} of finite errors")
    if kind == _RESULT_KIND and owner["test"] is not None and curve["pushes"].tolist() != cfg.curve_points():
        raise ValueError(f"{str(path)!r} is corrupt: its curve points are not {cfg.curve_points()}")
    _check_loop_content(path, state, kind)
    del state["owner"]
    return state


_PUSH_KEYS: tuple = ("action", *OBSERVATION_KEYS, *(("next", k) for k in OBSERVATION_KEYS))


def _check_loop_content(path: Path, state: dict[str, Any], kind: str) -> None:
    """What a loop file holds (beyond whose it is): the types, dtypes, shapes and values of its entries, each refused by
    name (a ValueError naming ``path`` and the entry)."""
    def corrupt(entry: str, what: str) -> ValueError:
        return ValueError(f"{str(path)!r} is corrupt: its {entry} must be {what}")

    sse = state["curve"]["heldout_sse"]
    if sse.dtype not in (torch.float32, torch.float64):
        raise corrupt("curve's heldout_sse", f"float64 (or float32) errors, not {sse.dtype}")
    if sse.numel() and not bool((sse >= 0).all()):
        raise corrupt("curve's heldout_sse", "errors >= 0 (a sum of squares)")
    pushes = state["pushes"]
    keys = set(pushes.keys(include_nested=True, leaves_only=True))
    missing = [k for k in _PUSH_KEYS if k not in keys]
    if missing:
        raise corrupt("pushes", f"a TensorDict [k, {EPISODE_STEPS}] with the push keys {list(_PUSH_KEYS)}; "
                      f"{missing} are missing")
    for k in _PUSH_KEYS:
        v = pushes.get(k)
        if not isinstance(v, torch.Tensor) or not v.is_floating_point():
            raise corrupt(f"pushes' {k!r}", "a floating-point tensor")
        if not bool(torch.isfinite(v).all()):
            raise corrupt(f"pushes' {k!r}", "finite")
    if kind != _RESULT_KIND:
        return
    history = state["history"]
    if not isinstance(history, list) or not all(isinstance(h, dict) for h in history):
        raise corrupt("history", f"a list of dicts (one a push), not {type(history).__name__}")
    if len(history) != pushes.batch_size[0]:
        raise corrupt("history", f"one dict a push ({pushes.batch_size[0]}), not {len(history)}")
    for i, h in enumerate(history):
        if not (is_int(h.get("position")) and 1 <= h["position"] <= 18 and is_finite_number(h.get("theta_deg"))
                and isinstance(h.get("random"), bool) and isinstance(h.get("region"), int)):
            raise corrupt(f"history[{i}]", "a push's {position: 1..18, theta_deg, region, random}")
    before = state["models_before_consolidation"]
    if not isinstance(before, dict) or not all(
            isinstance(k, int) and isinstance(sd, dict) and all(isinstance(t, torch.Tensor) for t in sd.values())
            for k, sd in before.items()):
        raise corrupt("models_before_consolidation", "a dict {region: a model's state dict of tensors}")
    consolidation = state["consolidation"]
    if not isinstance(consolidation, dict) or not all(
            isinstance(k, int) and isinstance(r, dict) and {"n", "before", "after", "best_epoch"} <= set(r)
            and all(is_finite_number(r[x]) for x in ("n", "before", "after", "best_epoch"))
            for k, r in consolidation.items()):
        raise corrupt("consolidation", "a dict {region: {n, before, after, best_epoch}} of finite numbers")
    seconds = state["consolidation_seconds"]
    if not is_finite_number(seconds) or seconds < 0:
        raise corrupt("consolidation_seconds", f"a finite number >= 0, not {seconds!r}")


def _loop_job(args: tuple) -> tuple[str, int]:
    model_path, d0_path, test_path, cfg_dict, method, seed, folder = args
    torch.set_num_threads(1)
    cfg = CuriosityConfig(**cfg_dict)
    cfg.progress = False
    run_loop(load_checkpoint(model_path), cfg, method, seed, folder, d0=load_dataset(d0_path), test=load_dataset(test_path))
    return method, seed


def restore_learner(model: LSTMWorldModel, cfg: CuriosityConfig, method: str, state: dict, *,
                    prior: TensorDictBase | None = None) -> RegionLearner:
    """A :class:`RegionLearner` holding a loop's saved state (with the method's interest model).

    ``prior``: the pushes the learner replays beside its own (the seed's D_0, as in the loop), for a learner
    that goes on learning or consolidates; None (the default) for one that only predicts."""
    learner = RegionLearner(model.to(cfg.device), PushCommandSpace(), cfg.learner_options(method),
                            make_train_config("default", lr=cfg.lr), prior=prior, interest=interest_factory(method, cfg.scenario_spec(), cfg.floor))
    try:
        learner.load_state_dict(state)
    except (ValueError, TypeError, KeyError, RuntimeError, AttributeError) as e:
        raise ValueError(f"a saved {method} learner state does not load ({type(e).__name__}: {e})") from None
    return learner
