"""The active loop with a world model curio never saw (examples/curiosity_gru.py): a GRU per region."""

from __future__ import annotations

import importlib.util
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "curiosity_gru.py"


def test_the_learner_grows_one_gru_per_region_and_they_learn_the_pushes() -> None:
    spec = importlib.util.spec_from_file_location("curiosity_gru", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = module.run(pushes=10, method="iac", seed=0, kappa=3, window=5, updates_per_push=2, held_out=8)
    assert len(out["regions"]) >= 2 and out["members"] == ["GRUWorldModel"]
    assert out["held_out"]["n_regions"] == len(out["regions"])
    # the region GRUs, trained in the loop, predict held-out pushes better than the untrained GRU they started from
    assert out["held_out"]["avg_sse"] < out["held_out_untrained"]["avg_sse"]
    assert out["held_out"]["position_mm"] < out["held_out_untrained"]["position_mm"]
