"""The paper's section 7: an offline machine on D_0, then curiosity (IAC) against chance.

Writes to OUT: table1.json (Table 1: Avg SSE of the offline machine, the
active ensemble and the random baselines on D_0 u D_1 and on held-out
pushes, mean and std over seeds), fig5_start_position_frequency.png,
fig6_region_frequency.png, fig7_region_progress.png, partition.png,
fig8_flip_ensemble.png, fig9_slide_ensemble.png, the held-out pushes
(heldout/), and per seed D_0 (seed_k/d0), the offline model and each loop's
pushes and final state. A killed run goes
on where it stopped with --resume OUT.

    python scripts/curiosity_collect.py --out runs/curiosity
    python scripts/curiosity_collect.py --resume runs/curiosity
"""

from __future__ import annotations

import dataclasses
import sys

from curio._cli import parse_config
from curio.intrinsic import CuriosityConfig, load_config, run_curiosity_experiment


@dataclasses.dataclass
class CuriosityCollectConfig(CuriosityConfig):
    """The curiosity experiment, from the command line.

    Attributes:
        resume: continue the experiment in this folder with its saved settings
            (the other flags are ignored).
    """

    resume: str | None = None


def main(argv: list[str] | None = None) -> None:
    cli = parse_config(CuriosityCollectConfig, argv, description=__doc__.split("\n")[0])
    fields = {f.name for f in dataclasses.fields(CuriosityConfig)}
    try:
        if cli.resume:
            cfg = load_config(cli.resume)
            cfg.progress = cli.progress
        else:
            cfg = CuriosityConfig(**{k: v for k, v in dataclasses.asdict(cli).items() if k in fields})
        run_curiosity_experiment(cfg)
    except (FileNotFoundError, ValueError) as e:
        sys.exit(f"curiosity_collect.py: error: {e}")


if __name__ == "__main__":
    main(sys.argv[1:])
