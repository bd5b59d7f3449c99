"""A sweep of the curiosity loop over seeds and a grid of settings, on the process pool or a Ray cluster.

Every setting of the grid (``--grid NAME=V1,V2 ...``, the cartesian product;
NAME is ``method`` or any setting of curiosity_collect.py, e.g. epsilon, kappa)
runs with each of --seeds seeds, starting from the base settings given by the
other flags (the same as curiosity_collect.py's). Writes OUT/sweep_table.csv
and OUT/sweep_table.json and prints the table: per setting the mean over
seeds and a bootstrap 95 % CI of the held-out and own-data errors, and the
paired difference of --metric against --baseline on the same seeds. A killed
sweep goes on with --resume OUT, skipping the finished runs (only
--progress/--no-progress, --workers, --device and --ray may be given with it).
With --ray every run is a Ray task (--ray alone starts a local Ray instance;
--ray HOST:PORT joins a cluster whose nodes see OUT at the same path).

    python scripts/sweep.py --out runs/sweep --grid method=active,random epsilon=0.1,0.3 --baseline method=random
    python scripts/sweep.py --resume runs/sweep
"""

from __future__ import annotations

import os

if "MUJOCO_GL" not in os.environ and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ["MUJOCO_GL"] = "egl"  # headless: dm_control would otherwise try GLFW (set before curio.envs loads it)

import dataclasses
import sys

from curio._cli import check_fields, given_fields, parse_config
from curio.experiments import CuriosityConfig
from curio.experiments._sweep import METRICS, load_sweep, parse_assignment, parse_grid, run_sweep


@dataclasses.dataclass
class SweepScriptConfig(CuriosityConfig):
    """A sweep of the curiosity loop, from the command line.

    Attributes:
        out: the sweep folder.
        grid: NAME=V1,V2,... per swept setting (method, epsilon, kappa, ...); the sweep runs their
            cartesian product (none: the --methods only).
        baseline: NAME=VALUE ... of the baseline setting (a partial one compares each setting
            with the one differing only there; default: the first setting).
        metric: the metric of the paired comparison (heldout_avg_sse or own_d0_d1_avg_sse).
        n_resamples: bootstrap resamples of every confidence interval.
        ci_seed: seed of the bootstrap resamples.
        resume: continue the sweep in this folder with its saved settings, skipping finished runs.
        overwrite: replace the sweep in OUT (only a sweep folder that curio wrote).
        ray: run each (setting, seed) as a Ray task: --ray alone starts a local Ray instance,
            --ray HOST:PORT joins that cluster; unset: the local process pool.
    """

    out: str = "runs/sweep"
    grid: tuple[str, ...] = ()
    baseline: tuple[str, ...] = ()
    metric: str = "heldout_avg_sse"
    n_resamples: int = 1000
    ci_seed: int = 0
    resume: str | None = None
    overwrite: bool = False
    ray: str | None = dataclasses.field(default=None, metadata={"const": "local", "metavar": "ADDRESS"})


_FREE = ("progress", "workers", "device", "ray")


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        cli = parse_config(SweepScriptConfig, argv, description=__doc__.split("\n")[0])
        check_fields(cli, {"ray": "?ray", "metric": "choice:" + "|".join(METRICS), "n_resamples": "int>=1",
                           "ci_seed": "int>=0"})
        engine = {} if cli.ray is None else {"engine": "ray", "ray_address": None if cli.ray == "local" else cli.ray}
        fields = {f.name for f in dataclasses.fields(CuriosityConfig)}
        if cli.resume is not None:
            refused = sorted(given_fields(SweepScriptConfig, argv) - set(_FREE) - {"resume"})
            if refused:
                flags = ", ".join("--" + n.replace("_", "-") for n in refused)
                raise ValueError(f"{flags} cannot be given with --resume: a sweep keeps the settings in its sweep.json "
                                 f"(only {', '.join('--' + n for n in _FREE)} may differ on resume)")
            d = load_sweep(cli.resume)
            base = d.pop("base")
            for name in _FREE[:-1]:
                setattr(base, name, getattr(cli, name))
            base.__post_init__()
            run_sweep(base, d.pop("grid"), resume=True, **d, **engine)
        else:
            base = CuriosityConfig(**{k: v for k, v in dataclasses.asdict(cli).items() if k in fields})
            baseline = {}
            for spec in cli.baseline:
                name, values = parse_assignment(spec)
                if len(values) != 1:
                    raise ValueError(f"--baseline takes one value per setting (NAME=VALUE), got {spec!r}")
                baseline[name] = values[0]
            run_sweep(base, parse_grid(cli.grid), baseline=baseline or None, metric=cli.metric, overwrite=cli.overwrite,
                      n_resamples=cli.n_resamples, ci_seed=cli.ci_seed, **engine)
    except (OSError, ValueError, TypeError, ImportError) as e:
        sys.exit(f"sweep.py: error: {e}")


if __name__ == "__main__":
    main(sys.argv[1:])
