"""The paper's section 7: an offline machine on D_0, then curiosity (IAC) against chance.

Writes to OUT: table1.json (Table 1: Avg SSE of the offline machine, the
active ensemble and the random baselines on D_0 u D_1 and on held-out
pushes, mean and std over seeds), fig5_start_position_frequency.png,
fig6_region_frequency.png, fig7_region_progress.png, partition.png,
fig8_flip_ensemble.png, fig9_slide_ensemble.png, the learning curves
(curves.json, curves.csv, sector_shares.csv, learning_curves.png,
sector_shares.png), the paired statistics of active against each rival
(statistics.json, statistics.md), the held-out pushes (heldout/), and per
seed D_0 (seed_k/d0), the offline model and each loop's pushes and final
state; the metrics as they happen (held-out error, regions, sector shares,
training losses) go to --logger (CSV by default: OUT/metrics and each loop's
metrics/ folder). --scenario distractor adds unlearnable and trivial sectors
(--observation-noise POS YAW sets its unlearnable pushes' observation noise);
--methods picks the loops: specs of interest models such as iac,
"iac(split=errors, floor=0.01)", "uniform(partition=iac)" or alp_gmm, or the
older method names (--list-methods prints them all). --config FILE reads
the settings from a TOML, YAML or JSON file, a section per group of --help (or
flat); the flags given beside it override the file, and a run folder's
config.json is such a file: --config OLD/config.json --out NEW runs it again. A killed
run goes on where it stopped with --resume OUT, wherever OUT was moved or
copied; with --resume only --progress/--no-progress, --workers, --device and
--ray may be given (the other settings are the run's own, in OUT/config.json).
A folder that holds a run is never replaced without --overwrite, and
--overwrite replaces only a run folder that curio wrote.

With --ray each (seed, method) loop is a Ray task (and D_0 is collected in Ray
tasks): --ray alone starts a local Ray instance, --ray HOST:PORT joins a
cluster started by ``ray start``. A task whose worker or node dies is rerun
and resumes from the loop's last checkpoint in OUT, so every node must see OUT
at the same path (a shared filesystem).

    python scripts/curiosity_collect.py --out runs/curiosity
    python scripts/curiosity_collect.py --config distractor.toml --out runs/distractor --seeds 10
    python scripts/curiosity_collect.py --resume runs/curiosity
    python scripts/curiosity_collect.py --out runs/distractor --scenario distractor \
        --methods active riac error_max random_regions --seeds 10
    python scripts/curiosity_collect.py --out runs/curiosity --ray
    python scripts/curiosity_collect.py --resume runs/curiosity --ray 10.0.0.1:6379
"""

from __future__ import annotations

import os

if "MUJOCO_GL" not in os.environ and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ["MUJOCO_GL"] = "egl"  # headless: dm_control would otherwise try GLFW (set before curio.envs loads it)

import dataclasses
import re
import sys

from curio._cli import check_fields, given_fields, parse_config
from curio.experiments import RESUME_FREE, CuriosityConfig, describe_methods, load_config, run_curiosity_experiment
from curio.experiments._config import CuriosityConfig as _Base


@dataclasses.dataclass
class CuriosityCollectConfig(CuriosityConfig):
    """The curiosity experiment, from the command line.

    Attributes:
        resume: continue the experiment in this folder with its saved settings
            (only --progress/--no-progress, --workers, --device and --ray may be given with it).
        overwrite: replace the curiosity run in OUT (only a run folder that curio wrote).
        ray: run the loops as Ray tasks: --ray alone starts a local Ray instance, --ray HOST:PORT
            joins that cluster (its nodes must see OUT at the same path); unset: the local process pool.
        list_methods: print the interest models a method may name (with their options), the presets and the
            older method names, then exit.
    """

    GROUPS = {**_Base.GROUPS, "run": (*_Base.GROUPS["run"], "resume", "overwrite", "ray", "list_methods")}
    HIDDEN = ("d0_positions", "error_timing", "replay_d0", "consolidate_lr_decay", "consolidate_holdout", "heldout_seed",
              "checkpoint_every", "device")

    HELP = {"scenario": "paper or distractor",
            "observation_noise": "unlearnable sector's noise: SD of position, yaw",
            "unlearnable_positions": "unlearnable sector (distractor: 1 4 7 10 13 16)",
            "trivial_positions": "trivial sector (distractor: 3 6 9 12 15 18)",
            "d0_size": "pushes in D_0", "test_size": "held-out pushes (one set for all seeds)",
            "offline": "checkpoint of the offline machine (unset: train)",
            "offline_max_epochs": "epoch cap of the offline training",
            "hidden_size": "LSTM memory blocks (unset: 10, the paper's)", "iterations": "pushes of each loop",
            "kappa": "split threshold", "epsilon": "probability of a random push",
            "n_candidates": "candidates ranked by learning progress", "lr": "region models' learning rate (Adam)",
            "updates_per_push": "gradient updates per push (library: 4)",
            "batch_size": "pushes per update (library: 8)", "methods": "loops: interest-model specs (--list-methods)",
            "floor": "floor of the methods with one (unset: 0.01)",
            "consolidate_epochs": "epochs of the pass after a loop (library: 0)",
            "consolidate_lr": "its learning rate (unset: --lr)",
            "consolidate_min_pushes": "smaller regions keep their models (unset: none)",
            "curve_every": "held-out score every this many pushes",
            "budgets": "pushes the paired statistics compare at", "bootstrap_resamples": "bootstrap resamples",
            "out": "the run folder", "seeds": "number of seeds", "seed_offset": "the first seed",
            "workers": "processes for the loops (unset: all cores)", "resume": "continue the run in this folder",
            "overwrite": "replace the curio run in OUT", "ray": "loops on Ray (alone: local; or HOST:PORT)",
            "list_methods": "print the interest models, presets and older names, and exit",
            "logger": "metrics as they happen: csv, tensorboard, wandb, mlflow, none"}

    resume: str | None = None
    overwrite: bool = False
    ray: str | None = dataclasses.field(default=None, metadata={"const": "local", "metavar": "ADDRESS"})
    list_methods: bool = False


# Script flags that cannot change a run's results either (beside RESUME_FREE).
SCRIPT_RESUME_FREE: tuple[str, ...] = ("ray",)


def engine_of(ray: str | None) -> dict:
    """``run_curiosity_experiment``'s engine arguments for the value of ``--ray``."""
    if ray is None:
        return {}
    return {"engine": "ray", "ray_address": None if ray == "local" else ray}


def flag_message(e: BaseException) -> str:
    """The library's error as the script's: ``CuriosityConfig.x_y`` named as the flag ``--x-y``, ``ray_address`` as
    ``--ray`` (only in messages about a setting itself, not in those about a run's config.json)."""
    text = str(e)
    if text.startswith("CuriosityConfig."):
        text = re.sub(r"CuriosityConfig\.(\w+)", lambda m: "--" + m.group(1).replace("_", "-"), text)
    elif text.startswith("ray_address="):
        text = "--ray " + text[len("ray_address="):]
    return text


def check_flags(cfg: CuriosityConfig, given: set[str]) -> None:
    """Refuse given flags whose values the run would silently ignore (before any work)."""
    if "curve_every" in given and cfg.curve_every > cfg.iterations:
        raise ValueError(f"--curve-every must be at most --iterations ({cfg.iterations}), got {cfg.curve_every}")
    if "budgets" in given:
        points = set(cfg.curve_points())
        bad = [b for b in cfg.budgets if b not in points]
        if bad:
            raise ValueError(f"--budgets must be points of the learning curves (multiples of --curve-every "
                             f"{cfg.curve_every} up to --iterations {cfg.iterations}, or {cfg.iterations}), got {bad}")


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        cli = parse_config(CuriosityCollectConfig, argv, description=__doc__.split("\n")[0])
    except (TypeError, ValueError) as e:
        sys.exit(f"curiosity_collect.py: error: {flag_message(e)}")
    if cli.list_methods:
        print(describe_methods())
        return
    fields = {f.name for f in dataclasses.fields(CuriosityConfig)}
    free = {name for name in RESUME_FREE if name in fields and name != "out"}
    try:
        check_fields(cli, {"ray": "?ray"})
        if cli.resume is not None:
            refused = sorted(given_fields(CuriosityCollectConfig, argv) - free - set(SCRIPT_RESUME_FREE) - {"resume"})
            if refused:
                flags = ", ".join("--" + name.replace("_", "-") for name in refused)
                allowed = ", ".join("--" + name.replace("_", "-") for name in sorted(free | set(SCRIPT_RESUME_FREE)))
                raise ValueError(f"{flags} cannot be given with --resume: a run keeps the settings in its config.json "
                                 f"(only {allowed} may differ on resume)")
            cfg = load_config(cli.resume)
            for name in free:
                setattr(cfg, name, getattr(cli, name))
            cfg.__post_init__()
            run_curiosity_experiment(cfg, resume=True, **engine_of(cli.ray))
        else:
            cfg = CuriosityConfig(**{k: v for k, v in dataclasses.asdict(cli).items() if k in fields})
            check_flags(cfg, given_fields(CuriosityCollectConfig, argv))
            run_curiosity_experiment(cfg, overwrite=cli.overwrite, **engine_of(cli.ray))
    except (OSError, ValueError, TypeError, ImportError, ConnectionError) as e:
        sys.exit(f"curiosity_collect.py: error: {flag_message(e)}")


if __name__ == "__main__":
    main(sys.argv[1:])
