"""A curiosity run's data and offline machines: D_0 and the held-out set, collected or reused, and each seed's
offline model, trained on its D_0 or loaded."""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase

from curio._engine import Engine
from curio.envs import (
    SceneSpec,
    action_to_command,
    check_scenario,
    check_start_positions,
    collect_dataset,
    load_dataset,
    load_dataset_metadata,
)
from curio.experiments._config import CuriosityConfig
from curio.experiments._metrics import stream_logger
from curio.experiments._seeds import stream_seed, torch_generator
from curio.world_models import (
    LSTMWorldModel,
    fit,
    load_checkpoint,
    make_train_config,
    make_world_model,
    save_checkpoint,
)


def _dataset(path: Path, n: int, seed: int, positions: Sequence[int] | None, progress: bool, workers: int | None,
             scenario: Any = None, engine: Engine | None = None) -> TensorDictBase:
    """The run's dataset at ``path``: collected (on ``engine``, default this process), or loaded if it is there and is
    the one this run collects."""
    scenario = check_scenario(scenario)
    if not os.path.lexists(path):
        return collect_dataset(n, seed=seed, out=path, start_positions=positions, progress=progress, num_workers=workers,
                               scenario=scenario, engine=engine)
    meta = load_dataset_metadata(path)
    want = {"n": n, "seed": seed, "start_positions": list(check_start_positions(positions)),
            "scenario": None if scenario.is_paper else json.loads(json.dumps(scenario.to_dict()))}
    got = {k: meta.get(k) for k in want}
    if got != want or SceneSpec.from_dict(meta["scene"]) != SceneSpec():
        raise ValueError(f"{str(path)!r} is not this run's dataset: it holds {got} (or another scene), this run needs "
                         f"{want}; it was not written by this run, so it is not reused (remove it, or start the run "
                         "in another folder)")
    return load_dataset(path)


def _dataset_digest(path: Path) -> str:
    entries = load_dataset_metadata(path)["entries"]
    return hashlib.sha256(json.dumps({k: v["sha256"] for k, v in sorted(entries.items())}).encode()).hexdigest()


def _model_digest(model: LSTMWorldModel) -> str:
    """SHA-256 of a model's state (names, dtypes, shapes and bytes)."""
    h = hashlib.sha256()
    for k, v in sorted(model.state_dict().items()):
        t = v.detach().cpu().contiguous()
        h.update(f"{k}:{t.dtype}:{tuple(t.shape)};".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def _offline_models(cfg: CuriosityConfig, d0s: Sequence[TensorDictBase], out: Path,
                    seeds: Sequence[int]) -> list[LSTMWorldModel]:
    """The offline machine of every seed, each trained on its D_0 from its seed's streams alone (:func:`_train_offline`).

    Models already saved (``seed_k/offline.pt``) are loaded instead;
    ``cfg.offline`` replaces the training by a given checkpoint.
    """
    seeds = list(seeds)
    paths = [out / f"seed_{s}" / "offline.pt" for s in seeds]
    owners = [{"seed": s, "d0_size": int(d.batch_size[0]), "run": cfg.digest(),
               "d0": _dataset_digest(out / f"seed_{s}" / "d0")} for s, d in zip(seeds, d0s)]
    if all(p.exists() for p in paths):
        models = []
        for p, owner in zip(paths, owners):
            model, extra = load_checkpoint(p, return_extra=True)
            if extra != owner:
                raise ValueError(f"{str(p)!r} is not this run's offline model (it was trained for another run, seed or "
                                 "D_0), so it is not reused; remove it, or start the run in another folder")
            models.append(model.to(cfg.device))
        return models
    if cfg.offline is not None:
        models = [load_checkpoint(cfg.offline).to(cfg.device) for _ in d0s]
    else:
        models = [_train_offline(cfg, d0, seed, out / "metrics") for d0, seed in zip(d0s, seeds)]
    for model, path, owner in zip(models, paths, owners):
        save_checkpoint(model, path, extra=owner)
    return models


def _train_offline(cfg: CuriosityConfig, d0: TensorDictBase, seed: int, metrics: Path) -> LSTMWorldModel:
    """A seed's offline machine, trained on its D_0 (Algorithm 1): a tenth held out for early stopping.

    The initial weights, the held-out tenth and the shuffles each come from a stream of the seed
    (``offline_init``, ``offline_split``, ``offline_fit``), so the model is the seed's alone. Its losses
    are logged per epoch to the stream ``offline_seed<seed>`` under ``metrics`` (``cfg.logger``).
    """
    n = int(d0.batch_size[0])
    n_test = max(1, n // 10)
    perm = torch.randperm(n, generator=torch_generator(seed, "offline_split"))
    config = make_train_config("default", max_epochs=cfg.offline_max_epochs, hidden_size=cfg.hidden_size)
    model = make_world_model(config, generator=torch_generator(seed, "offline_init"), device=cfg.device)
    fit(model, d0[perm[n_test:]], d0[perm[:n_test]], config, generator=torch_generator(seed, "offline_fit"),
        progress=cfg.progress, logger=stream_logger(cfg.logger, metrics, f"offline_seed{seed}"))
    return model




def _prepare_data(cfg: CuriosityConfig, out: Path, engine: Engine | None = None
                  ) -> tuple[dict[int, dict[str, TensorDictBase]], dict[int, LSTMWorldModel]]:
    """The held-out set, every seed's D_0 (collected on ``engine``, from the run's scenario) and offline model
    (trained here, stacked), in ``out``."""
    scenario = cfg.scenario_spec()
    seeds = cfg.seed_list
    data: dict[int, dict[str, TensorDictBase]] = {}
    # One held-out set for every seed and machine: uniformly random pushes over all 18 positions, from the scenario.
    test = _dataset(out / "heldout", cfg.test_size, stream_seed(cfg.heldout_seed, "heldout"), None, cfg.progress,
                    cfg.workers, scenario, engine)
    for seed in seeds:
        d0 = _dataset(out / f"seed_{seed}" / "d0", cfg.d0_size, stream_seed(seed, "d0"), cfg.d0_positions, cfg.progress,
                      cfg.workers, scenario, engine)
        data[seed] = {"d0": d0, "test": test}
    models = dict(zip(seeds, _offline_models(cfg, [data[s]["d0"] for s in seeds], out, seeds)))
    return data, models



def push_positions(pushes: TensorDictBase) -> list[int]:
    """The start position of each push [N, T] (decoded from its first action; all 18 positions allowed)."""
    return [int(action_to_command(a, None)[0]) for a in pushes["action"][:, 0].numpy()]
