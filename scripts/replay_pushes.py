"""Learn a finished curiosity run's pushes again, in their order and shuffled: which pushes, or when?

Each loop's pushes are given to a fresh learner that chooses nothing (the
run's random-with-the-partition learner: IAC's partition rule and the run's
training), in the order the loop made them and shuffled, and its ensemble is
scored on the run's held-out pushes (each part of a scenario's held-out set).
If a method's pushes, learned by the same learner in the same shuffled order,
give a higher held-out error than another method's, its deficit lies in which
pushes it chose, not in when it made them. Prints the means and the paired
comparisons (bootstrap 95% CI over seeds, wins) and writes RUN/replay.json
and RUN/replay.csv. With --sectors S ... it writes RUN/replay_S....json and .csv, and
sets each method's replays beside its replays of every push (RUN/replay.json, if
an earlier run of this script wrote it with the same seeds), paired by seed.

    python scripts/replay_pushes.py --run runs/distractor10
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import sys
from pathlib import Path

from curio._cli import check_fields, parse_config
from curio._io import atomic_write_json, atomic_write_text
from curio.experiments import load_config, paired, replay_pushes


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
        workers: processes (default: all cores).
        resamples: bootstrap resamples of the paired intervals.
        progress: show a progress bar.
    """

    run: str = "runs/curiosity"
    methods: tuple[str, ...] = ()
    orders: tuple[str, ...] = ("recorded", "shuffled")
    sectors: tuple[str, ...] = ()
    kappa: int | None = None
    workers: int | None = None
    resamples: int = 10_000
    progress: bool = True


def _fmt(p: dict) -> str:
    star = " *" if p["ci_excludes_zero"] else ""
    return (f"{p['reference_mean']:.5f} vs {p['rival_mean']:.5f} (ratio {p['ratio']:.3f}); diff {p['mean_difference']:+.5f} "
            f"[{p['ci_low']:+.5f}, {p['ci_high']:+.5f}]{star}; wins {p['reference_wins']}/{p['n']}")


def _against_all_pushes(result: dict, path: Path, resamples: int, run_kappa: int) -> dict | None:
    """Each method's replays of every push with the run's kappa (an earlier run of this script, ``path``) against
    these, paired by seed."""
    try:
        every = json.loads(path.read_text())
        rows = every["rows"]
        if (every.get("sectors") is not None or every.get("seeds") != result["seeds"]
                or every.get("kappa", run_kappa) != run_kappa):
            return None
    except (OSError, ValueError, KeyError, TypeError):
        return None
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
                    these = [] if result["sectors"] is None else [f"only {'+'.join(result['sectors'])}"]
                    if result["kappa"] != run_kappa:
                        these.append(f"kappa {result['kappa']}")
                    label = f"{m}, {o}: all pushes vs {', '.join(these)}"
                    out.setdefault(part, {})[label] = paired(theirs, mine, resamples=resamples)
    return out or None


def main(argv: list[str] | None = None) -> dict:
    cfg = parse_config(ReplayConfig, argv, description=__doc__.split("\n")[0])
    try:
        check_fields(cfg, {"run": "str", "workers": "?int>=1", "resamples": "int>=1", "progress": "bool", "kappa": "?int>=2"})
        result = replay_pushes(cfg.run, methods=list(cfg.methods) or None, orders=tuple(cfg.orders),
                               sectors=tuple(cfg.sectors) or None, kappa=cfg.kappa,
                               workers=cfg.workers, resamples=cfg.resamples, progress=cfg.progress)
    except (FileNotFoundError, ValueError, TypeError) as e:
        sys.exit(f"replay_pushes.py: error: {e}")
    print(f"replays of {cfg.run} ({result['scenario']} scenario, seeds {result['seeds']}), learned by {result['learner']}'s "
          f"learner (kappa {result['kappa']}){'' if result['sectors'] is None else ', only the pushes from ' + ' and '.join(result['sectors'])}; "
          "held-out Avg SSE before consolidation")
    for part, means in result["means"].items():
        print(f"{part}: " + ", ".join(f"{k} {v:.5f}" for k, v in means.items()))
    print("\npaired by seed (first vs second; diff = second - first, positive: the first is lower; *: the CI excludes 0)")
    for part, comparisons in result["comparisons"].items():
        for name, p in comparisons.items():
            print(f"  {part:<12} {name:<42} {_fmt(p)}")
    out = Path(cfg.run)
    if result["sectors"] is not None or cfg.kappa is not None:
        result["against_all_pushes"] = _against_all_pushes(result, out / "replay.json", cfg.resamples,
                                                           load_config(out).kappa)
        for part, comparisons in (result["against_all_pushes"] or {}).items():
            for name, p in comparisons.items():
                print(f"  {part:<12} {name:<42} {_fmt(p)}")
        if result["against_all_pushes"] is None:
            print(f"  (no replay of all pushes with the same seeds in {out / 'replay.json'} to set these beside)")
    name = "replay" if result["sectors"] is None else "replay_" + "_".join(result["sectors"])
    if cfg.kappa is not None:
        name += f"_kappa{cfg.kappa}"
    atomic_write_json(out / f"{name}.json", result)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(result["rows"][0]))
    writer.writeheader()
    writer.writerows(result["rows"])
    atomic_write_text(out / f"{name}.csv", buf.getvalue())
    return result


if __name__ == "__main__":
    main(sys.argv[1:])
