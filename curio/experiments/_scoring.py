"""Scoring of a finished curiosity run: each seed's row of Table 1 and the table over seeds.

Each machine is tested on D_0 u D_1 of the reference loop (``active`` if run: the paper's Table 1
protocol) and on the run's held-out pushes; a consolidated machine also gets its numbers before the
consolidation.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
from tensordict import TensorDictBase

import curio
from curio.experiments._config import CuriosityConfig
from curio.intrinsic import RegionLearner
from curio.world_models import LSTMWorldModel, sequence_errors

__all__ = ["score_seed", "table1"]


def _mean_std(values: Sequence[float]) -> tuple[float, float]:
    t = torch.tensor(values, dtype=torch.float64)
    return float(t.mean()), float(t.std()) if len(values) > 1 else 0.0


def score_seed(cfg: CuriosityConfig, seed: int, d0: TensorDictBase, test: TensorDictBase, model: LSTMWorldModel,
               results: Mapping[tuple[str, int], dict], learners: Mapping[tuple[str, int], RegionLearner]) -> dict[str, Any]:
    """Seed ``seed``'s row of Table 1: the offline machine and each method's (its ensemble), on D_0 u D_1 and held out.

    Each loop's result gets ``heldout_final`` (the consolidated machine's error on each held-out push).
    """
    row: dict[str, Any] = {"seed": seed}
    d1 = results[("active", seed)]["pushes"] if "active" in cfg.methods else results[(cfg.methods[0], seed)]["pushes"]
    union = torch.cat([d0, d1], 0)
    row["offline"] = {"avg_sse": float(sequence_errors(model, union).mean()),
                      "heldout_avg_sse": float(sequence_errors(model, test).mean())}
    for method in cfg.methods:
        ens = learners[(method, seed)].ensemble()
        own = torch.cat([d0, results[(method, seed)]["pushes"]], 0)
        held = ens.sequence_errors(test).detach()  # its float32 mean is Table 1's number, as it always was
        row[method] = {"avg_sse": float(ens.sequence_errors(union).mean()),
                       "own_d0_d1_avg_sse": float(ens.sequence_errors(own).mean()),
                       "heldout_avg_sse": float(held.mean()),
                       "n_regions": len(ens.members)}
        results[(method, seed)]["heldout_final"] = held.double()
        before = results[(method, seed)].get("models_before_consolidation")
        if cfg.consolidate_epochs and before is not None:
            for k, sd in before.items():
                ens.member(k).load_state_dict(sd)
            row[method]["before_consolidation"] = {"avg_sse": float(ens.sequence_errors(union).mean()),
                                                   "heldout_avg_sse": float(ens.sequence_errors(test).mean()),
                                                   "consolidation_seconds": results[(method, seed)].get("consolidation_seconds")}
    return row


def table1(cfg: CuriosityConfig, per_seed: list[dict[str, Any]], loops_seconds: float) -> dict[str, Any]:
    """Table 1 over seeds: each machine's mean and std of its rows' numbers, the settings, and the rows."""
    table: dict[str, Any] = {}
    for name in ("offline", *cfg.methods):
        sse = [r[name]["avg_sse"] for r in per_seed]
        held = [r[name]["heldout_avg_sse"] for r in per_seed]
        mean, std = _mean_std(sse)
        hmean, hstd = _mean_std(held)
        table[name] = {"avg_sse": mean, "std": std, "heldout_avg_sse": hmean, "heldout_std": hstd, "per_seed": sse}
        if all("before_consolidation" in r[name] for r in per_seed):
            b = [r[name]["before_consolidation"] for r in per_seed]
            (bm, bs), (bhm, bhs) = _mean_std([x["avg_sse"] for x in b]), _mean_std([x["heldout_avg_sse"] for x in b])
            table[name]["before_consolidation"] = {"avg_sse": bm, "std": bs, "heldout_avg_sse": bhm, "heldout_std": bhs}
    table["config"] = {**cfg.stored(), "curio_version": curio.__version__, "seed_list": cfg.seed_list,
                       "test_set": "D_0 u D_1 of the active run (Table 1); heldout: uniform pushes over all 18 positions",
                       "loops_seconds": loops_seconds}
    table["per_seed"] = per_seed
    return table
