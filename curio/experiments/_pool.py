"""Paired comparisons pooled over several runs of the same experiment with different seeds.

Ten seeds are often too few to size an effect whose per-seed values have a
heavy tail. :func:`pooled_comparison` reads the loops of several finished runs
of ``curiosity_collect.py`` that differ only in their seeds (and in the methods
each ran), takes two methods' held-out error at one budget on one part of the
held-out set, and compares them paired by seed: per run, and over all the
runs' seeds together. Each pair stays within its run (the same D_0, offline
model and held-out set); the runs' held-out sets may differ.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter, NullLocator

from curio._checks import is_int, is_real
from curio._io import atomic_write, check_file_path
from curio.envs import SECTORS, load_dataset
from curio.experiments._data import push_positions
from curio.experiments._run_folder import _load_loop, load_config
from curio.experiments._stats import check_resamples, geometric_ratio, paired

__all__ = ["POOL_FREE", "PLOT_LABELLED_SEEDS", "pooled_comparison", "plot_pooled"]

POOL_FREE: tuple[str, ...] = ("seeds", "seed_offset", "methods", "budgets", "bootstrap_resamples")
"""The settings in which pooled runs may differ; they must agree on every other stored setting."""


def _part_values(run: Path, cfg: Any, methods: Sequence[str], part: str, at: int) -> dict[str, list[float]]:
    """Each method's per-seed mean held-out error on ``part`` at ``at`` pushes (the machine before consolidation)."""
    scenario = cfg.scenario_spec()
    sectors = [scenario.sector(p) for p in push_positions(load_dataset(run / "heldout"))]
    mask = torch.tensor([part == "all" or s == part for s in sectors])
    if not bool(mask.any()):
        present = sorted(set(sectors))
        raise ValueError(f"part {part!r} has no held-out pushes in run {str(run)!r} (its parts: 'all', {present})")
    out: dict[str, list[float]] = {}
    for m in methods:
        vals = []
        for seed in cfg.seed_list:
            curve = _load_loop(run, m, seed, cfg).result["curve"]  # checked as load_loop_result does; config.json read once
            k = curve["pushes"].tolist().index(at)
            vals.append(float(curve["heldout_sse"][k].double()[mask].mean()))
        out[m] = vals
    return out


def pooled_comparison(
    runs: Sequence[str | os.PathLike],
    reference: str,
    rival: str,
    *,
    part: str = "learnable",
    at: int | None = None,
    resamples: int = 10_000,
) -> dict[str, Any]:
    """Two methods' held-out error compared, paired by seed, per run and pooled over runs.

    Args:
        runs: finished run folders of ``curiosity_collect.py`` that agree on every stored setting but
            those of :data:`POOL_FREE`, with no seed in two of them; each ran both methods.
        reference: the method compared (e.g. ``"active"``).
        rival: the method it is compared with (e.g. ``"random_regions"``).
        part: the part of each run's held-out set: ``"all"`` or a sector (``"learnable"``, ...).
        at: the budget, in pushes: one of the runs' curve points (default: the last, the loop's end).
        resamples: bootstrap resamples of every interval.

    Returns:
        ``{"reference", "rival", "part", "at", "runs": [{"run", "seeds", "paired", "geometric"}],
        "pooled": {"seeds", "paired", "geometric"}, "per_seed": [{"run", "seed", reference, rival,
        "ratio"}]}``; ``paired`` is :func:`~curio.experiments.paired` (a positive ``mean_difference``:
        the reference's error is lower) and ``geometric`` is
        :func:`~curio.experiments.geometric_ratio` of the same values.

    Raises:
        FileNotFoundError: a run folder, or one of its loops, is missing.
        ValueError: no runs, runs that differ in a setting outside :data:`POOL_FREE` (named) or share a
            seed, a method a run did not run, the reference as its own rival, a part with no held-out
            pushes, or ``at`` not a curve point.
        TypeError: ``runs`` is a single path instead of a sequence of them, not a sequence, or holds something
            other than a path; ``reference``, ``rival`` or ``part`` is not a str.

    Examples:
        >>> pooled_comparison([], "active", "random_regions")
        Traceback (most recent call last):
        ...
        ValueError: runs must name at least one run folder, got none
    """
    if isinstance(runs, (str, os.PathLike)):
        raise TypeError(f"runs must be a sequence of run folders, got the single path {str(runs)!r}")
    if isinstance(runs, (bytes, bytearray)) or not isinstance(runs, Iterable):
        raise TypeError(f"runs must be a sequence of run folders (str or os.PathLike), got {type(runs).__name__}")
    runs = list(runs)
    for r in runs:
        if not isinstance(r, (str, os.PathLike)) or isinstance(r, bytes) or isinstance(os.fspath(r), bytes):
            raise TypeError(f"runs must hold run folders (str or os.PathLike), got the item {r!r}")
    for name, value in (("reference", reference), ("rival", rival), ("part", part)):
        if not isinstance(value, str):
            raise TypeError(f"{name} must be a str, got {value!r}")
    folders = [Path(r) for r in runs]
    if not folders:
        raise ValueError("runs must name at least one run folder, got none")
    if reference == rival:
        raise ValueError(f"rival must differ from reference, got {rival!r} for both")
    if part not in ("all", *SECTORS):
        raise ValueError(f"part must be one of {['all', *SECTORS]}, got {part!r}")
    check_resamples(resamples)  # before any run is read
    cfgs = [load_config(f) for f in folders]
    first = {k: v for k, v in cfgs[0].stored().items() if k not in POOL_FREE}
    for f, cfg in zip(folders[1:], cfgs[1:]):
        this = {k: v for k, v in cfg.stored().items() if k not in POOL_FREE}
        for key in sorted(set(first) | set(this)):
            if first.get(key) != this.get(key):
                raise ValueError(f"runs differ in the setting {key!r}: {first.get(key)!r} in {str(folders[0])!r}, "
                                 f"{this.get(key)!r} in {str(f)!r} (only {', '.join(POOL_FREE)} may differ)")
    seen: dict[int, Path] = {}
    for f, cfg in zip(folders, cfgs):
        for m in (reference, rival):
            if m not in cfg.methods:
                raise ValueError(f"method {m!r} is not one of the methods {list(cfg.methods)} of run {str(f)!r}")
        for s in cfg.seed_list:
            if s in seen:
                raise ValueError(f"seed {s} is in two runs ({str(seen[s])!r} and {str(f)!r}): a seed is pooled once")
            seen[s] = f
    points = cfgs[0].curve_points()
    at = points[-1] if at is None else at
    if not is_int(at) or at not in points:
        raise ValueError(f"at must be one of the runs' curve points {points}, got {at!r}")
    out: dict[str, Any] = {"reference": reference, "rival": rival, "part": part, "at": at, "runs": [], "per_seed": []}
    ours: list[float] = []
    theirs: list[float] = []
    for f, cfg in zip(folders, cfgs):
        vals = _part_values(f, cfg, (reference, rival), part, at)
        a, b = vals[reference], vals[rival]
        out["runs"].append({"run": str(f), "seeds": cfg.seed_list, "paired": paired(a, b, resamples=resamples),
                            "geometric": geometric_ratio(a, b, resamples=resamples)})
        out["per_seed"] += [{"run": str(f), "seed": s, reference: x, rival: y, "ratio": x / y}
                            for s, x, y in zip(cfg.seed_list, a, b)]
        ours += a
        theirs += b
    out["pooled"] = {"seeds": [r["seed"] for r in out["per_seed"]], "paired": paired(ours, theirs, resamples=resamples),
                     "geometric": geometric_ratio(ours, theirs, resamples=resamples)}
    return out


PLOT_LABELLED_SEEDS = 200
"""The most seeds :func:`plot_pooled` labels one by one; beyond them the figure's width stops growing."""

PLOT_RATIO_LIMIT = 1e6
"""The log axis of :func:`plot_pooled` spans at most ``[1 / PLOT_RATIO_LIMIT, PLOT_RATIO_LIMIT]``: a ratio beyond is drawn at the edge as a triangle."""


def _positive(value: Any, what: str) -> float:
    """``value`` as a float if it is a finite real number > 0 (a point on the log axis), else a ValueError."""
    if not is_real(value) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"result: {what} must be a finite number > 0 (drawn on a log axis), got {value!r}")
    return float(value)


def _checked_pooled(result: Any) -> tuple:
    """What :func:`plot_pooled` draws from ``result``, every key and value checked first."""
    def get(d: Any, key: str, where: str) -> Any:
        if not isinstance(d, Mapping) or key not in d:
            raise ValueError(f"result must be pooled_comparison's output, got one without {where}{key!r}")
        return d[key]

    ref, rival = get(result, "reference", ""), get(result, "rival", "")
    get(result, "part", ""), get(result, "at", "")
    rows = get(result, "per_seed", "")
    pooled = get(result, "pooled", "")
    geo, paired_ = get(pooled, "geometric", "pooled/"), get(pooled, "paired", "pooled/")
    if not isinstance(rows, Sequence) or isinstance(rows, (str, bytes)) or not rows:
        raise ValueError(f"result: per_seed must be a non-empty list of the seeds' rows, got {rows!r:.80}")
    for k in ("geometric_mean_ratio", "ci_low", "ci_high"):
        _positive(get(geo, k, "pooled/geometric/"), f"pooled/geometric/{k}")
    _positive(get(paired_, "ratio", "pooled/paired/"), "pooled/paired/ratio")
    ratios, runs = [], []
    for i, r in enumerate(rows):
        for k in ("run", "seed", "ratio"):
            get(r, k, f"per_seed[{i}]/")
        ratios.append(_positive(r["ratio"], f"per_seed[{i}]/ratio"))
        runs.append(str(r["run"]))
    return ref, rival, rows, geo, paired_, ratios, runs


def _num(v: float) -> str:
    """Three decimals, or three significant digits for a number too large or small for them."""
    return f"{v:.3f}" if 1e-3 <= v < 1e4 else f"{v:.3g}"


_RATIO_TICKS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.35, 1.5, 1.75, 2.0, 2.5, 3.0, 4.0, 5.0, 7.0, 10.0)


def plot_pooled(result: dict[str, Any], path: str | os.PathLike) -> Path:
    """Each seed's ratio reference / rival of a :func:`pooled_comparison`, on a log axis, grouped by run.

    Drawn over them: 1 (no difference), the geometric mean of the ratios with its 95% band, and the ratio
    of the means, so that one can see whether a few seeds carry the ratio of means. Written atomically.

    Args:
        result: :func:`pooled_comparison`'s output (or the JSON it was written to, read back).
        path: the PNG file.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    With more than :data:`PLOT_LABELLED_SEEDS` seeds the figure keeps the width of that many and labels
    only matplotlib's ticks, not every seed. A ratio beyond :data:`PLOT_RATIO_LIMIT` either way is drawn
    at the axis's edge as a triangle, and the legend counts them; the legend's numbers are the true ones.

    Raises:
        ValueError: ``result`` lacks the per-seed values or the pooled statistics (or a key the title or the
            legend reads), has no seeds, or a ratio, a bound or a mean that is not a finite number > 0 (a log
            axis); ``path`` is an existing folder or lies under a file.
        TypeError: ``path`` is not a path.
    """
    ref, rival, rows, geo, pooled, ratios, runs = _checked_pooled(result)
    path = check_file_path(path, "path")
    n = len(rows)
    fig = Figure(figsize=(max(5.0, 0.22 * min(n, PLOT_LABELLED_SEEDS) + 2.0) + 2.6, 3.6), constrained_layout=True)
    ax = fig.subplots()
    x = list(range(len(rows)))
    names = list(dict.fromkeys(runs))
    lim_lo, lim_hi = 1.0 / PLOT_RATIO_LIMIT, PLOT_RATIO_LIMIT
    clip = lambda v: min(max(v, lim_lo), lim_hi)  # noqa: E731 - beyond the axis, at its edge
    for name in names:
        idx = [k for k in x if runs[k] == name]
        inside = [k for k in idx if lim_lo <= ratios[k] <= lim_hi]
        dots = ax.scatter(inside, [ratios[k] for k in inside], s=14, zorder=3,
                          label=f"{Path(name).name} (seeds {rows[idx[0]]['seed']}-{rows[idx[-1]]['seed']})")
        for side, marker in ((lambda v: v > lim_hi, "^"), (lambda v: v < lim_lo, "v")):
            out = [k for k in idx if side(ratios[k])]
            if out:
                ax.scatter(out, [clip(ratios[k]) for k in out], s=30, marker=marker, zorder=3, color=dots.get_facecolor()[0],
                           clip_on=False)
    beyond = sum(not lim_lo <= r <= lim_hi for r in ratios)
    if beyond:
        ax.scatter([], [], s=30, marker="^", color="gray", label=f"{beyond} seed(s) beyond {1 / PLOT_RATIO_LIMIT:g} or {PLOT_RATIO_LIMIT:g}, at the edge")
    ax.axhline(1.0, color="black", lw=0.8)
    ax.axhspan(clip(geo["ci_low"]), clip(geo["ci_high"]), color="tab:green", alpha=0.15, lw=0)
    ax.axhline(clip(geo["geometric_mean_ratio"]), color="tab:green", lw=1.2,
               label=f"geometric mean {_num(geo['geometric_mean_ratio'])} [{_num(geo['ci_low'])}, {_num(geo['ci_high'])}]")
    ax.axhline(clip(pooled["ratio"]), color="tab:red", lw=1.2, ls="--", label=f"ratio of means {_num(pooled['ratio'])}")
    ax.set_yscale("log")
    shown = [clip(v) for v in (*ratios, geo["ci_low"], geo["ci_high"], pooled["ratio"], 1.0)]
    lo, hi = min(shown) / 1.05, max(shown) * 1.05
    ax.set_ylim(lo, hi)
    if hi / lo <= 1e3:
        ticks = [t for t in _RATIO_TICKS if lo <= t <= hi]
    else:  # a wide range: decades (the ratios' ticks would overlap)
        ticks = [10.0 ** e for e in range(math.floor(math.log10(lo)), math.ceil(math.log10(hi)) + 1) if lo <= 10.0 ** e <= hi]
    ax.yaxis.set_minor_locator(NullLocator())
    ax.set_yticks(ticks, [f"{t:g}" for t in ticks], fontsize=7)
    if n <= PLOT_LABELLED_SEEDS:
        ax.set_xticks(x, [str(r["seed"]) for r in rows], fontsize=6, rotation=90)
    else:  # too many seeds to label each: matplotlib's ticks, labelled with the seed at each (the width is capped)
        ax.xaxis.set_major_formatter(FuncFormatter(
            lambda v, _: str(rows[int(v)]["seed"]) if float(v).is_integer() and 0 <= int(v) < n else ""))
        ax.tick_params(axis="x", labelsize=6, labelrotation=90)
    ax.set_xlabel("seed")
    ax.set_ylabel("ratio (log axis)")
    # over the whole figure, legend included: an axes title this long ran off the figure's left edge
    fig.suptitle(f"held-out Avg SSE, {result['part']} part, at {result['at']} pushes: {ref} / {rival}, per seed", fontsize=9)
    ax.grid(alpha=0.3, which="both", axis="y")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # outside: it hides no seed
    return atomic_write(Path(path), lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
