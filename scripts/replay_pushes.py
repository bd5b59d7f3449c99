"""Learn a finished curiosity run's pushes again, in their order and shuffled: which pushes, or when?

Each loop's pushes are given to a fresh learner that chooses nothing (the
run's random-with-the-partition learner: IAC's partition rule and the run's
training), in the order the loop made them and shuffled, and its ensemble is
scored on the run's held-out pushes (each part of a scenario's held-out set);
it also says what the model of each held-out push learned from (its leaf's
pushes, the D_0 pushes it replays, and its lineage's pushes).
If a method's pushes, learned by the same learner in the same shuffled order,
give a higher held-out error than another method's, its deficit lies in which
pushes it chose, not in when it made them. Prints the means and the paired
comparisons (bootstrap 95% CI over seeds, wins) and writes RUN/replay.json
and RUN/replay.csv. With --sectors S ... it writes RUN/replay_S....json and .csv, and
sets each method's replays beside its replays of every push (RUN/replay.json, if
an earlier run of this script wrote it with the same seeds), paired by seed; so
do --kappa K, --lr LR and --learner random (one model instead of a model per
region), each adding to the file name.

    python scripts/replay_pushes.py --run runs/distractor10
"""

from __future__ import annotations

import os

if "MUJOCO_GL" not in os.environ and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ["MUJOCO_GL"] = "egl"  # headless: dm_control would otherwise try GLFW (set before curio.envs loads it)

import csv
import dataclasses
import io
import json
import sys
from pathlib import Path

from curio._cli import check_fields, parse_config
from curio._io import atomic_write_json, atomic_write_text
from curio.experiments import format_paired, load_config, paired, replay_pushes


@dataclasses.dataclass
class ReplayConfig:
    """Settings of the replay.

    Attributes:
        run: a finished run folder of curiosity_collect.py.
        methods: the run's methods whose pushes are replayed; the first is compared with each other
            (default: active and random_regions).
        orders: the orders of the replays: recorded (the loop's), shuffled, or both.
        sectors: replay only the pushes from these sectors (learnable, unlearnable, trivial; default: all pushes).
        kappa: the replaying learner's split threshold instead of the run's (a leaf region holds at most kappa
            pushes; default: the run's).
        learner: the learner that replays: random_regions (a model per leaf region of IAC's partition) or random
            (one model that learns every push, replaying all pushes and all of D_0).
        lr: the replaying learner's learning rate instead of the run's (default: the run's).
        workers: processes (default: all cores).
        resamples: bootstrap resamples of the paired intervals.
        progress: show a progress bar.
    """

    run: str = "runs/curiosity"
    methods: tuple[str, ...] = ()
    orders: tuple[str, ...] = ("recorded", "shuffled")
    sectors: tuple[str, ...] = ()
    kappa: int | None = None
    learner: str = "random_regions"
    lr: float | None = None
    workers: int | None = None
    resamples: int = 10_000
    progress: bool = True


def _settings(result: dict, run_kappa: int | None, run_lr: float) -> tuple:
    """A replay's learner, split threshold and learning rate (older files lack the keys: the run's)."""
    learner = result.get("learner", "random_regions")
    return learner, None if learner == "random" else result.get("kappa", run_kappa), result.get("lr", run_lr)


def _variant(result: dict, run_kappa: int | None, run_lr: float, *, sectors: bool = True) -> list[str]:
    """How a replay differs from the replay of every push by the run's own learner (empty: it does not)."""
    these = [f"only {'+'.join(result['sectors'])}"] if sectors and result.get("sectors") is not None else []
    learner, kappa, lr = _settings(result, run_kappa, run_lr)
    if learner != "random_regions":
        these.append(f"learner {learner}")
    elif kappa != run_kappa:
        these.append(f"kappa {kappa}")
    if lr != run_lr:
        these.append(f"lr {lr:g}")
    return these


def _stem(sectors: list[str] | None, learner: str, kappa: int | None, lr: float | None) -> str:
    """The file name of a replay's JSON and CSV (without the suffix)."""
    name = "replay" if sectors is None else "replay_" + "_".join(sectors)
    if learner != "random_regions":
        name += f"_{learner}"
    if kappa is not None:
        name += f"_kappa{kappa}"
    if lr is not None:
        name += f"_lr{lr:g}"
    return name


def _against_all_pushes(result: dict, path: Path, resamples: int, run_kappa: int, run_lr: float) -> dict | None:
    """Each method's replays of every push (an earlier run of this script, ``path``) against these, paired by
    seed: by the same learner where these replay only some sectors, else by the run's own learner."""
    mine_settings = _settings(result, run_kappa, run_lr)
    want = mine_settings if result.get("sectors") is not None else ("random_regions", run_kappa, run_lr)
    try:
        every = json.loads(path.read_text())
        rows = every["rows"]
        if every.get("seeds") != result["seeds"] or every.get("sectors") is not None or _settings(
                every, run_kappa, run_lr) != want:
            return None
    except (OSError, ValueError, KeyError, TypeError):
        return None
    these = ", ".join(_variant(result, run_kappa, run_lr))
    if result.get("sectors") is not None and _variant(result, run_kappa, run_lr, sectors=False):
        these = f"only {'+'.join(result['sectors'])} ({', '.join(_variant(result, run_kappa, run_lr, sectors=False))})"
    out: dict = {}
    for part in result["means"]:
        key = f"heldout_{part}"
        for m in result["methods"]:
            for o in result["orders"]:
                def values(rs: list) -> list | None:
                    by_seed = {r.get("seed"): r.get(key) for r in rs if r.get("method") == m and r.get("order") == o}
                    vals = [by_seed.get(seed) for seed in result["seeds"]]
                    return vals if all(isinstance(v, float) for v in vals) else None
                mine, theirs = values(result["rows"]), values(rows)
                if mine is not None and theirs is not None and len(mine) >= 2:
                    label = f"{m}, {o}: all pushes vs {these}"
                    out.setdefault(part, {})[label] = paired(theirs, mine, resamples=resamples)
    return out or None


def main(argv: list[str] | None = None) -> dict:
    cfg = parse_config(ReplayConfig, argv, description=__doc__.split("\n")[0])
    try:
        check_fields(cfg, {"run": "str", "workers": "?int>=1", "resamples": "int>=1", "progress": "bool", "kappa": "?int>=2",
                           "learner": "choice:random_regions|random", "lr": "?frac"})
        result = replay_pushes(cfg.run, methods=list(cfg.methods) or None, orders=tuple(cfg.orders),
                               sectors=tuple(cfg.sectors) or None, kappa=cfg.kappa, learner=cfg.learner, lr=cfg.lr,
                               workers=cfg.workers, resamples=cfg.resamples, progress=cfg.progress)
    except FileNotFoundError as e:  # the run folder, or a file of it
        sys.exit(f"replay_pushes.py: error: --run: {e}")
    except (OSError, ValueError, TypeError) as e:
        sys.exit(f"replay_pushes.py: error: {e}")
    learned = f"kappa {result['kappa']}" if result["kappa"] is not None else "one model"
    print(f"replays of {cfg.run} ({result['scenario']} scenario, seeds {result['seeds']}), learned by {result['learner']}'s "
          f"learner ({learned}, lr {result['lr']:g}){'' if result['sectors'] is None else ', only the pushes from ' + ' and '.join(result['sectors'])}; "
          "held-out Avg SSE before consolidation")
    for part, means in result["means"].items():
        print(f"{part}: " + ", ".join(f"{k} {v:.5f}" for k, v in means.items()))
    print("\nwhat the model of a held-out push learned from (means over seeds): the leaves that predict the part's "
          "held-out pushes; per held-out push, the replayed pushes in its leaf, the D_0 pushes it replays, and the "
          "replayed pushes that trained its model or the models it was copied from")
    for part, cover in result["coverage"].items():
        for k, c in cover.items():
            print(f"  {part:<12} {k:<26} leaves {c['leaves']:5.1f}  leaf pushes {c['region_pushes']:5.1f}  "
                  f"D_0 pushes {c['region_prior']:6.1f}  lineage pushes {c['lineage_pushes']:6.1f}")
    print("\npaired by seed (first vs second; diff = second - first, positive: the first is lower; *: the CI excludes 0)")
    for part, comparisons in result["comparisons"].items():
        for name, p in comparisons.items():
            print(f"  {part:<12} {name:<42} {format_paired(p)}")
    out = Path(cfg.run)
    run = load_config(out)
    if _variant(result, run.kappa, run.lr):
        reference = out / (_stem(None, cfg.learner, cfg.kappa, cfg.lr) if result["sectors"] is not None else "replay")
        reference = reference.with_suffix(".json")
        result["against_all_pushes"] = _against_all_pushes(result, reference, cfg.resamples, run.kappa, run.lr)
        for part, comparisons in (result["against_all_pushes"] or {}).items():
            for name, p in comparisons.items():
                print(f"  {part:<12} {name:<42} {format_paired(p)}")
        if result["against_all_pushes"] is None:
            print(f"  (no replay of all pushes by the same learner with the same seeds in {reference} to set these beside)")
    name = _stem(result["sectors"], cfg.learner, cfg.kappa, cfg.lr)
    atomic_write_json(out / f"{name}.json", result)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(result["rows"][0]))
    writer.writeheader()
    writer.writerows(result["rows"])
    atomic_write_text(out / f"{name}.csv", buf.getvalue())
    return result


if __name__ == "__main__":
    main(sys.argv[1:])
