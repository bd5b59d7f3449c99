"""Compare two methods over the seeds of several curiosity runs that differ only in their seeds.

Each pair (the reference's and the rival's held-out error on one part of the
held-out set at one budget) stays within its run, so it shares that run's
D_0, offline model and held-out set; the pairs of all the runs are pooled.
Prints, per run and pooled, the ratio of the means with the paired
difference's bootstrap 95% CI and the reference's wins, and the geometric
mean of the per-seed ratios with
its CI and the median ratio (statistics that one seed with a heavy-tailed
error cannot carry). Writes the figures to --out as JSON, and a plot of every
seed's ratio to --figure as PNG, if given.

    python scripts/pool_seeds.py --runs runs/a runs/b --reference active --rival random_regions --part learnable
"""

from __future__ import annotations

import os

if "MUJOCO_GL" not in os.environ and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ["MUJOCO_GL"] = "egl"  # headless: dm_control would otherwise try GLFW (set before curio.envs loads it)

import dataclasses
import sys
from typing import Any

from curio._cli import check_fields, parse_config
from curio._io import atomic_write_json, check_file_path
from curio.experiments import MAX_RESAMPLES, format_paired, load_config, plot_pooled, pooled_comparison


@dataclasses.dataclass
class PoolConfig:
    """Settings of the pooled comparison.

    Attributes:
        runs: finished run folders of curiosity_collect.py that differ only in their seeds (and methods).
        reference: the method compared.
        rival: the method it is compared with.
        part: the part of the held-out set: all, learnable, unlearnable or trivial.
        at: the budget in pushes, one of the runs' curve points (default: the last).
        resamples: bootstrap resamples of every interval.
        out: write the comparison to this JSON file (default: print only).
        figure: plot each seed's ratio, the geometric mean with its band and the ratio of means to this PNG file.
    """

    runs: tuple[str, ...] = ()
    reference: str = "active"
    rival: str = "random_regions"
    part: str = "learnable"
    at: int | None = None
    resamples: int = 10_000
    out: str | None = None
    figure: str | None = None


def _geometric(g: dict[str, Any]) -> str:
    return (f"geometric mean of the ratios {g['geometric_mean_ratio']:.3f} [{g['ci_low']:.3f}, {g['ci_high']:.3f}]"
            f"{' *' if g['ci_excludes_one'] else ''}, median {g['median_ratio']:.3f}, lower on {g['reference_lower']}/{g['n']}")


def main(argv: list[str] | None = None) -> dict:
    cfg = parse_config(PoolConfig, argv, description=__doc__.split("\n")[0])
    try:
        check_fields(cfg, {"reference": "str", "rival": "str", "part": "choice:all|learnable|unlearnable|trivial",
                           "at": "?int>=1", "resamples": f"int>=1<={MAX_RESAMPLES}", "out": "?str",
                           "figure": "?str"})
        if not cfg.runs:
            raise ValueError("--runs: give at least one run folder")
        if cfg.reference == cfg.rival:
            raise ValueError(f"--rival must differ from --reference, got {cfg.rival!r} for both")
        out = None if cfg.out is None else check_file_path(cfg.out, "--out")
        figure = None if cfg.figure is None else check_file_path(cfg.figure, "--figure")
        if out is not None and figure is not None and out.resolve() == figure.resolve():
            raise ValueError(f"--out and --figure must be different files, got {cfg.out!r} for both")
        for run in cfg.runs:
            try:
                methods = load_config(run).methods
            except FileNotFoundError as e:
                raise ValueError(f"--runs: {e}") from None
            for flag, m in (("--reference", cfg.reference), ("--rival", cfg.rival)):
                if m not in methods:
                    raise ValueError(f"{flag}: method {m!r} is not one of the methods {list(methods)} of run {run!r}")
        result = pooled_comparison(list(cfg.runs), cfg.reference, cfg.rival, part=cfg.part, at=cfg.at,
                                   resamples=cfg.resamples)
    except (OSError, ValueError, TypeError) as e:
        sys.exit(f"pool_seeds.py: error: {e}")
    print(f"{cfg.reference} vs {cfg.rival}: held-out Avg SSE on the {result['part']} part at {result['at']} pushes "
          "(before consolidation); diff = rival - reference, positive: the reference is lower; *: the CI excludes 0 "
          "(the geometric mean's: excludes 1)")
    for r in result["runs"]:
        print(f"  {r['run']} (seeds {r['seeds'][0]}-{r['seeds'][-1]}): {format_paired(r['paired'])}")
        print(f"      {_geometric(r['geometric'])}")
    pooled = result["pooled"]
    print(f"  pooled ({len(pooled['seeds'])} seeds): {format_paired(pooled['paired'])}")
    print(f"      {_geometric(pooled['geometric'])}")
    if figure is not None:  # first, and the JSON only once it is written: a figure refused leaves no JSON behind
        try:
            plot_pooled(result, figure)
        except (OSError, ValueError) as e:
            sys.exit(f"pool_seeds.py: error: --figure: {e}")
    if out is not None:
        try:
            atomic_write_json(out, result)
        except BaseException as e:
            if figure is not None:
                figure.unlink(missing_ok=True)  # not one output without the other
            if isinstance(e, OSError):
                sys.exit(f"pool_seeds.py: error: --out: {e}")
            raise
    return result


if __name__ == "__main__":
    main()
