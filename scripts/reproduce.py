"""Re-create the figures and tables that the documentation shows, as one folder of artefacts.

Each target runs the repository's scripts with the settings that ``docs/results.md`` quotes, keeps their
run folders under ``OUT/runs/`` (each can be resumed with the script's own ``--resume``) and copies what the
docs show into ``OUT/<topic>/`` under the names ``docs/artefacts/`` uses:

    python scripts/reproduce.py push --out artefacts        # the animations and a forecast; about 3 min
    python scripts/reproduce.py paper --out artefacts       # Fig. 4, Table 1 over 10 seeds, Figs. 5-9; about 15 min
    python scripts/reproduce.py distractor --out artefacts  # the distractor scenario, the oracle, the variant; about 50 min
    python scripts/reproduce.py all --out artefacts         # all three; about 70 min
    python scripts/reproduce.py all --dry-run               # the commands and the files, nothing run

The times are those of a 2-core x86-64 machine without a GPU (``docs/results.md`` gives each run's own).
``--seeds N`` runs fewer seeds than the docs (a quick check; the numbers then differ from theirs).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import subprocess
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NamedTuple

ROOT = Path(__file__).resolve().parents[1]
TARGETS = ("push", "paper", "distractor", "all")
MINUTES = {"push": 3, "paper": 15, "distractor": 50}
"""Expected minutes of each target on 2 cores (from the runs ``docs/results.md`` quotes)."""

log = logging.getLogger("reproduce")


class Step(NamedTuple):
    """One run of a script (``argv``, or ``action`` for work done in this process) and the files it yields.

    ``copies`` maps a file the run writes (relative to ``run``) to its name under OUT; ``writes`` lists the
    files the step writes under OUT itself.
    """

    name: str
    argv: tuple[str, ...] = ()
    run: str | None = None
    copies: tuple[tuple[str, str], ...] = ()
    writes: tuple[str, ...] = ()
    action: Callable[[Path], None] | None = None

    def outputs(self) -> list[str]:
        return [dst for _, dst in self.copies] + list(self.writes)


def _script(name: str, *args: str) -> tuple[str, ...]:
    return (sys.executable, str(ROOT / "scripts" / name), *args)


def _pool(run: str, reference: str, out: str, figure: str) -> tuple[str, ...]:
    return _script("pool_seeds.py", "--runs", run, "--reference", reference, "--rival", "random_regions",
                   "--at", "300", "--out", out, "--figure", figure)


def steps(target: str, out: Path, seeds: int = 10) -> list[Step]:
    """The steps of ``target`` writing into ``out``, in the order they run."""
    if target not in TARGETS:
        raise ValueError(f"target must be one of {', '.join(TARGETS)}, got {target!r}")
    if target == "all":
        return [s for t in TARGETS[:-1] for s in steps(t, out, seeds)]
    runs = out / "runs"
    n = ("--seeds", str(seeds))
    if target == "push":
        return [Step("push", action=render_pushes,
                     writes=("push/slide.gif", "push/flip.gif", "push/slide.png", "push/flip.png", "push/forecast_flip.gif"))]
    if target == "paper":
        wm, paper = str(runs / "world_model"), str(runs / "paper")
        return [
            Step("world model (Fig. 4)", _script("train_world_model.py", "--out", wm), wm,
                 tuple((f, f"world_model/{f}") for f in ("cv_summary.json", "fig4_sse_vs_size.png", "fig8_flip.png", "fig9_slide.png"))),
            Step("Table 1, Figs. 5-9", _script("curiosity_collect.py", "--out", paper, *n), paper,
                 tuple((f, f"paper/{f}") for f in ("table1.json", "statistics.json", "learning_curves.png",
                                                   "fig5_start_position_frequency.png", "fig6_region_frequency.png",
                                                   "fig7_region_progress.png", "partition.png", "fig8_flip_ensemble.png",
                                                   "fig9_slide_ensemble.png"))),
        ]
    dis, oracle, variant = str(runs / "distractor"), str(runs / "oracle"), str(runs / "variant")
    scenario = ("--scenario", "distractor")
    return [
        Step("distractor: IAC and its rivals", _script("curiosity_collect.py", "--out", dis, *scenario, "--methods", "active",
                                                       "riac", "error_max", "random_regions", *n), dis,
             (("statistics.json", "distractor/statistics.json"), ("sector_shares.png", "distractor/sector_shares.png"),
              ("learning_curves.png", "distractor/learning_curves.png"))),
        Step("distractor: the oracle", _script("curiosity_collect.py", "--out", oracle, *scenario, "--methods", "active",
                                               "oracle", "random_regions", *n), oracle,
             (("statistics.json", "distractor/oracle_statistics.json"),
              ("learning_curves.png", "distractor/learning_curves_with_oracle.png"))),
        Step("distractor: the oracle against uniform choice",
             _pool(oracle, "oracle", str(out / "distractor/oracle_vs_uniform.json"), str(out / "distractor/oracle_vs_uniform_each_seed.png")),
             writes=("distractor/oracle_vs_uniform.json", "distractor/oracle_vs_uniform_each_seed.png")),
        Step("distractor: the variant", _script("curiosity_collect.py", "--out", variant, *scenario, "--methods",
                                                "active_own_spread_esplit_floor", "random_regions", "random_regions_esplit",
                                                "--kappa", "50", "--hidden-size", "40", "--consolidate-epochs", "0", *n), variant,
             (("statistics.json", "variant/statistics.json"), ("learning_curves.png", "variant/learning_curves.png"),
              ("sector_shares.png", "variant/sector_shares.png"))),
        Step("distractor: the variant against uniform choice",
             _pool(variant, "active_own_spread_esplit_floor", str(out / "variant/vs_uniform.json"), str(out / "variant/vs_uniform_each_seed.png")),
             writes=("variant/vs_uniform.json", "variant/vs_uniform_each_seed.png")),
    ]


def render_pushes(out: Path, seed: int = 0) -> None:
    """The slide and the flip as GIFs and PNG strips, and a world model's open-loop forecast of the flip as a ghost.

    The model is the ``default`` preset trained on ``collect_dataset(200, seed=seed)`` (160 pushes to train,
    40 to stop early); its initial weights and batch order come from streams of ``seed`` named by their use.
    """

    from curio.envs import HoldCommand, collect_dataset, command_to_action, make_push_env, render_push
    from curio.world_models import fit, make_train_config, make_world_model, open_loop_forecast

    push = out / "push"
    push.mkdir(parents=True, exist_ok=True)
    for name, position in (("slide", 5), ("flip", 17)):
        render_push(position, 90.0, push / f"{name}.gif")
        render_push(position, 90.0, push / f"{name}.png")
    init, order = _stream(seed, "forecast model weights"), _stream(seed, "forecast model batches")
    data = collect_dataset(200, seed=seed, progress=False)
    config = make_train_config("default")
    model = make_world_model(config, generator=init)
    fit(model, data[:160], data[160:], config, generator=order, progress=True)
    pushed = make_push_env().rollout(91, HoldCommand(command_to_action(17, 90.0)))
    forecast = open_loop_forecast(model, pushed.unsqueeze(0))[0]
    render_push(17, 90.0, push / "forecast_flip.gif", ghost=forecast)


def _stream(seed: int, purpose: str):
    """A torch generator of the stream ``purpose`` of ``seed`` (:func:`curio.seeds.stream_generator`)."""
    from curio.seeds import stream_generator

    return stream_generator(seed, purpose)


def plan(target: str, out: Path, seeds: int) -> dict:
    """What ``target`` would run and write, as JSON-able data (``--dry-run`` prints it)."""
    chosen = steps(target, out, seeds)
    return {
        "target": target,
        "out": str(out),
        "minutes_on_2_cores": sum(MINUTES[t] for t in (TARGETS[:-1] if target == "all" else (target,))),
        "steps": [{"name": s.name, "command": list(s.argv) if s.argv else f"in process: {s.action.__name__}",
                   "run": s.run} for s in chosen],
        "files": sorted(f for s in chosen for f in s.outputs()),
    }


def run(target: str, out: Path, seeds: int) -> list[Path]:
    """Run every step of ``target`` and copy its files into ``out``; returns the files written."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    written = []
    for step in steps(target, out, seeds):
        log.info("%s", step.name)
        if step.action is not None:
            step.action(out)
        elif step.run is not None and (Path(step.run) / "cv_summary.json").exists():
            log.info("  %s is finished; kept", step.run)
        else:
            argv = list(step.argv)
            if step.run is not None and (Path(step.run) / "config.json").exists():
                argv = argv[:2] + ["--resume", step.run]  # a killed run continues where it stopped, with its own settings
            for dst in step.writes:
                (out / dst).parent.mkdir(parents=True, exist_ok=True)
            subprocess.run(argv, check=True, cwd=ROOT, env=env)
        for src, dst in step.copies:
            target_path = out / dst
            target_path.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(Path(step.run) / src, target_path)
        written += [out / f for f in step.outputs()]
    return written


def parse(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description="Re-create the artefacts the documentation shows. Expected time on 2 cores: "
        + ", ".join(f"{t} about {m} min" for t, m in MINUTES.items()) + f", all about {sum(MINUTES.values())} min.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("target", choices=TARGETS, help="which artefacts: push, paper, distractor or all")
    parser.add_argument("--out", default="artefacts", help="the folder of artefacts (run folders go to OUT/runs)")
    parser.add_argument("--seeds", type=int, default=10, help="seeds of each curiosity run (the docs: 10)")
    parser.add_argument("--dry-run", action="store_true", help="print the steps and the files as JSON, run nothing")
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error(f"--seeds must be >= 1, got {args.seeds}")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse(argv)
    out = Path(args.out).resolve()
    if args.dry_run:
        print(json.dumps(plan(args.target, out, args.seeds), indent=1))
        return 0
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl"  # this script's own process, before dm_control is imported
    for path in run(args.target, out, args.seeds):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
