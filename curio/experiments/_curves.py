"""Learning curves of the curiosity experiment: held-out error and sector shares against pushes.

Every loop of :func:`curio.experiments.run_curiosity_experiment` scores its
machine on the held-out pushes at the points of
:meth:`~curio.experiments.CuriosityConfig.curve_points` (``curve`` in its
result). :func:`learning_curves` turns those into, per method and per sector
of the held-out set (``"all"``, and in a scenario with sectors the
``learnable``/``unlearnable``/``trivial`` parts), the per-seed mean error at
each point and the mean over seeds with a 95% percentile-bootstrap band
(:func:`torchrl.collectors.bootstrap_estimate`, seeded); and the share of
each loop's pushes so far (and in the window since the last point) in each
sector of the command space. :func:`write_curves` writes ``curves.json``,
``curves.csv``, ``sector_shares.csv``, ``learning_curves.png`` and
``sector_shares.png`` (finite numbers only: :mod:`curio.experiments._publish`;
the shares at 0 pushes, which have no value, are None).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from matplotlib.figure import Figure
from torchrl.collectors import bootstrap_estimate

from curio._io import atomic_write, atomic_write_text
from curio.experiments._publish import finite_csv, finite_json
from curio.envs import SECTORS, Scenario

__all__ = ["learning_curves", "write_curves", "band", "plot_learning_curves", "plot_sector_shares"]

_BAND_SEED = 20_240_613


def band(values: torch.Tensor, *, resamples: int = 10_000, seed: int = _BAND_SEED) -> dict[str, list[float]]:
    """Mean over seeds and its 95% percentile-bootstrap interval, per point.

    Args:
        values: per-seed values ``[S, K]`` (seeds, points).
        resamples: bootstrap resamples.
        seed: seed of the resampling.

    Returns:
        ``{"mean": [K], "ci_low": [K], "ci_high": [K]}`` (with one seed the band is the value itself).

    Examples:
        >>> import torch
        >>> b = band(torch.tensor([[1.0, 2.0], [3.0, 2.0]]), resamples=200)
        >>> b["mean"], b["ci_low"][1], b["ci_high"][1]
        ([2.0, 2.0], 2.0, 2.0)
    """
    if not isinstance(values, torch.Tensor) or values.ndim != 2 or values.shape[0] < 1:
        raise ValueError(f"values must be a tensor [seeds >= 1, points], got {getattr(values, 'shape', type(values))}")
    v = values.to(torch.float64)
    g = torch.Generator().manual_seed(seed)
    # bootstrap_estimate computes in torch's default dtype (float32 unless the caller changed it).
    est = bootstrap_estimate(v.T, statistic="mean", confidence=0.95, num_resamples=resamples, generator=g)
    return {"mean": v.mean(0).tolist(), "ci_low": est["ci_low"].tolist(), "ci_high": est["ci_high"].tolist()}


def learning_curves(
    cfg: Any,
    results: Mapping[tuple[str, int], Mapping[str, Any]],
    test_sectors: Sequence[str],
    scenario: Scenario,
) -> dict[str, Any]:
    """The learning curves and sector shares of a finished experiment (JSON-ready).

    Args:
        cfg: the experiment's :class:`~curio.experiments.CuriosityConfig`.
        results: each loop's result by (method, seed): its ``curve``
            (``pushes`` ``[K]``, ``heldout_sse`` ``[K, N_test]``), its ``history``
            (one dict with ``"position"`` per push) and, optionally,
            ``heldout_final`` ``[N_test]`` (the consolidated machine's errors).
        test_sectors: the sector of each held-out push.
        scenario: the run's scenario (the sectors of the command space).

    Returns:
        A dict with ``"points"``, ``"methods"``, ``"seeds"``, ``"sectors"``,
        ``"heldout"`` (``{method: {sector: {"per_seed": [S][K], "mean", "ci_low", "ci_high"}}}``),
        ``"final"`` (``{method: {sector: [S]}}``) and ``"shares"``
        (``{method: {sector: {"cumulative": {...}, "window": {...}}}}``); ``sectors`` are ``"all"`` and the scenario's
        sectors present in the held-out set (none but ``"all"`` in the paper's).
    """
    methods, seeds = list(cfg.methods), list(cfg.seed_list)
    points = list(cfg.curve_points())
    sectors = ["all"] + ([s for s in SECTORS if s in set(test_sectors)] if not scenario.is_paper else [])
    masks = {s: torch.tensor([True] * len(test_sectors)) if s == "all" else torch.tensor([t == s for t in test_sectors])
             for s in sectors}
    resamples = int(getattr(cfg, "bootstrap_resamples", 10_000))
    heldout: dict[str, Any] = {}
    final: dict[str, Any] = {}
    shares: dict[str, Any] = {}
    space_sectors = list(SECTORS) if not scenario.is_paper else ["learnable"]
    for method in methods:
        heldout[method], final[method], shares[method] = {}, {}, {}
        curves = []
        for seed in seeds:
            res = results[(method, seed)]
            got = res["curve"]["pushes"].tolist()
            if got != points:
                raise ValueError(f"the {method} loop of seed {seed} has curve points {got}, not {points}")
            curves.append(res["curve"]["heldout_sse"].to(torch.float64))
        per = torch.stack(curves)  # [S, K, N]
        for s in sectors:
            vals = per[:, :, masks[s]].mean(-1)  # [S, K]
            heldout[method][s] = {"per_seed": vals.tolist(), **band(vals, resamples=resamples)}
            if all("heldout_final" in results[(method, seed)] for seed in seeds):
                final[method][s] = [float(results[(method, seed)]["heldout_final"].double()[masks[s]].mean()) for seed in seeds]
        cum = {s: [] for s in space_sectors}
        win = {s: [] for s in space_sectors}
        for seed in seeds:
            sec = [scenario.sector(int(h["position"])) for h in results[(method, seed)]["history"]]
            for s in space_sectors:
                hits = torch.tensor([x == s for x in sec], dtype=torch.float64)
                c = torch.cat([torch.zeros(1, dtype=torch.float64), hits.cumsum(0)])
                cum[s].append([float(c[p] / p) if p else None for p in points])
                win[s].append([float((c[p] - c[q]) / (p - q)) if p > q else None for q, p in zip([0, *points[:-1]], points)])
        for s in space_sectors:
            shares[method][s] = {}
            for name, table in (("cumulative", cum[s]), ("window", win[s])):
                t = torch.tensor([row[1:] for row in table], dtype=torch.float64)  # point 0 has no pushes: None
                shares[method][s][name] = {"per_seed": table, **{k: [None, *v] for k, v in band(t, resamples=resamples).items()}}
    return {"points": points, "methods": methods, "seeds": seeds, "sectors": sectors, "space_sectors": space_sectors,
            "scenario": scenario.name, "heldout": heldout, "final": final, "shares": shares,
            "note": "heldout: mean one-step error (Avg SSE, normalised units) of the machine before consolidation on the "
                    "held-out pushes of each sector; final: the consolidated machine after the last push; shares: share "
                    "of the loop's pushes in each sector of the command space, so far (cumulative) or since the last "
                    "point (window); bands: 95% percentile bootstrap over seeds"}



def _banded_panels(path: str | Path, curves: Mapping[str, Any], panels: Sequence[str], x: Sequence[int], band_of: Any,
                   *, xlabel: str, ylabel: str, panel_title: str, title: str, ylim: tuple[float, float] | None = None) -> Path:
    """One panel per entry of ``panels``, one curve per method with its 95% band (``band_of(method, panel)``:
    ``{"mean", "ci_low", "ci_high"}`` over ``x``); the title's details go to a second line over a single panel."""
    fig = Figure(figsize=(4.2 * len(panels), 3.6), constrained_layout=True)
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    for ax, s in zip(axes, panels):
        for method in curves["methods"]:
            c = band_of(method, s)
            (line,) = ax.plot(x, c["mean"], label=method, marker="o", ms=2.5)
            ax.fill_between(x, c["ci_low"], c["ci_high"], color=line.get_color(), alpha=0.2, lw=0)
        if ylim is not None:
            ax.set_ylim(*ylim)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(f"{panel_title}: {s}")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    head, details = title.split("; ", 1)
    fig.suptitle(f"{head};{chr(10) if len(panels) == 1 else ' '}{details}")
    return atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))


def plot_learning_curves(curves: Mapping[str, Any], path: str | Path) -> Path:
    """Held-out error against pushes, one panel per sector, one curve per method (mean over seeds, 95% band)."""
    return _banded_panels(path, curves, curves["sectors"], curves["points"], lambda m, s: curves["heldout"][m][s],
                          xlabel="pushes in the loop (count)", ylabel="held-out Avg SSE (normalised units)",
                          panel_title="held-out pushes",
                          title=f"Learning curves ({curves['scenario']} scenario; mean of {len(curves['seeds'])} seeds, "
                                "95% bootstrap band)")


def plot_sector_shares(curves: Mapping[str, Any], path: str | Path) -> Path:
    """Share of each method's pushes in each sector of the command space, per window between curve points."""
    def window(method: str, s: str) -> dict[str, list[float]]:  # the first point (0 pushes) has no window
        c = curves["shares"][method][s]["window"]
        return {k: c[k][1:] for k in ("mean", "ci_low", "ci_high")}

    return _banded_panels(path, curves, curves["space_sectors"], curves["points"][1:], window,
                          xlabel="pushes in the loop (count, end of window)",
                          ylabel="share of the window's pushes (fraction)", panel_title="sector", ylim=(0, 1),
                          title=f"Where the pushes go ({curves['scenario']} scenario; mean over seeds, 95% bootstrap band)")


def write_curves(curves: Mapping[str, Any], out: str | Path) -> list[Path]:
    """Write ``curves.json``, ``curves.csv``, ``sector_shares.csv`` and the two figures to ``out`` (atomically).

    Raises:
        ValueError: a number of ``curves`` is not finite (named, with the file; nothing more is written).
    """
    out = Path(out)
    atomic_write_text(out / "curves.json", finite_json(dict(curves), str(out / "curves.json")))
    rows: list[list[Any]] = [["method", "sector", "pushes", "mean", "ci_low", "ci_high",
                              *[f"seed_{s}" for s in curves["seeds"]]]]
    for method in curves["methods"]:
        for s in curves["sectors"]:
            c = curves["heldout"][method][s]
            for k, p in enumerate(curves["points"]):
                rows.append([method, s, p, c["mean"][k], c["ci_low"][k], c["ci_high"][k], *[v[k] for v in c["per_seed"]]])
    atomic_write_text(out / "curves.csv", finite_csv(rows, str(out / "curves.csv")))
    rows = [["method", "sector", "pushes", "kind", "mean", "ci_low", "ci_high", *[f"seed_{s}" for s in curves["seeds"]]]]
    for method in curves["methods"]:
        for s in curves["space_sectors"]:
            for kind in ("cumulative", "window"):
                c = curves["shares"][method][s][kind]
                for k, p in enumerate(curves["points"][1:], start=1):
                    rows.append([method, s, p, kind, c["mean"][k], c["ci_low"][k], c["ci_high"][k],
                                 *[v[k] for v in c["per_seed"]]])
    atomic_write_text(out / "sector_shares.csv", finite_csv(rows, str(out / "sector_shares.csv")))
    return [out / "curves.json", out / "curves.csv", out / "sector_shares.csv",
            plot_learning_curves(curves, out / "learning_curves.png"), plot_sector_shares(curves, out / "sector_shares.png")]
