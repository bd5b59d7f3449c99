"""Paired statistics of the curiosity experiment: does one method beat another, and how sure are we?

Every method of a run shares each seed's D_0, offline model and the held-out
set, so a comparison is paired by seed. :func:`paired` gives, for the
errors of a reference method and a rival on the same seeds, the mean of the
paired difference (rival - reference: positive when the reference predicts
better), its 95% percentile-bootstrap interval
(:func:`torchrl.collectors.paired_comparison`, seeded) and the seeds where
the reference wins. :func:`paired_statistics` applies it to the learning
curves (:mod:`curio.experiments._curves`) at the run's budgets, per sector of
the held-out set, compares the sector shares of the pushes and gives the
reference's error over the offline machine's; :func:`write_statistics` writes
``statistics.json`` and ``statistics.md`` (finite numbers only:
:mod:`curio.experiments._publish`).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torchrl.collectors import paired_comparison

from curio._checks import is_int, is_real
from curio._io import atomic_write_text
from curio.experiments._publish import finite_json

__all__ = ["paired", "format_paired", "ratio_interval", "geometric_ratio", "paired_statistics", "write_statistics", "format_statistics"]

_STATS_SEED = 31_337


MAX_RESAMPLES = 10**7
"""The most bootstrap resamples an interval takes (each resample holds one value per seed)."""


def _values(x: Any, name: str) -> torch.Tensor:
    """``x``, a 1-D sequence of real numbers (one per seed), as a float64 tensor; a clear error naming ``name`` else."""
    if x is None or isinstance(x, (str, bytes, bytearray, Mapping)) or not isinstance(x, Iterable):
        raise TypeError(f"{name} must be a sequence of real numbers (one per seed), got {type(x).__name__}")
    if isinstance(x, (torch.Tensor, np.ndarray)) and x.ndim != 1:
        raise ValueError(f"{name} must be 1-D (one value per seed), got an array of shape {tuple(x.shape)}")
    items = list(x)
    for v in items:
        if isinstance(v, (torch.Tensor, np.ndarray)):
            ok = v.ndim == 0 and (v.dtype.is_floating_point or (not v.dtype.is_complex and v.dtype != torch.bool)) \
                if isinstance(v, torch.Tensor) else v.ndim == 0 and v.dtype.kind in "fiu"
            if ok and isinstance(v, torch.Tensor) and v.device.type == "meta":
                ok = False
        else:
            ok = is_real(v)
        if not ok:
            raise TypeError(f"{name} must hold real numbers (one per seed), got the item {v!r}")
    try:
        return torch.as_tensor(items, dtype=torch.float64)
    except (OverflowError, RuntimeError) as e:  # an int beyond float range
        raise ValueError(f"{name} must hold finite numbers within float range ({e})") from None


def _per_seed_pair(x: Sequence[float], y: Sequence[float], names: tuple[str, str],
                   resamples: Any) -> tuple[torch.Tensor, torch.Tensor]:
    """Two equally long, non-empty, finite per-seed sequences as float64 tensors (``resamples`` checked too)."""
    a = _values(x, names[0])
    b = _values(y, names[1])
    if a.ndim != 1 or a.shape != b.shape or len(a) == 0:
        raise ValueError(f"{names[0]} and {names[1]} must be equally long non-empty sequences, got {tuple(a.shape)} "
                         f"and {tuple(b.shape)}")
    if not (torch.isfinite(a).all() and torch.isfinite(b).all()):
        raise ValueError(f"{names[0]} and {names[1]} must be finite numbers")
    check_resamples(resamples)
    return a, b


def check_resamples(resamples: Any) -> None:
    """Refuse (ValueError naming ``resamples``) a resample count that is not an int in [1, :data:`MAX_RESAMPLES`]."""
    if not is_int(resamples) or not 1 <= resamples <= MAX_RESAMPLES:
        raise ValueError(f"resamples must be an int >= 1 and <= {MAX_RESAMPLES}, got {resamples!r}")


def _generator(seed: Any) -> torch.Generator:
    """A CPU generator seeded by ``seed`` (an int), refusing anything else by name."""
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, numbers.Integral):
        raise TypeError(f"seed must be an int, got {seed!r}")
    try:
        return torch.Generator().manual_seed(int(seed))
    except (RuntimeError, OverflowError, ValueError) as e:
        raise ValueError(f"seed must be an int in [-2**63, 2**64), got {seed!r}") from e


def _finite(name: str, value: float, what: str) -> float:
    if not math.isfinite(value):
        raise ValueError(f"reference and rival: {what} {name} is {value} (the values are too large or too far apart "
                         "for float64)")
    return value


def _exp(x: float, what: str) -> float:
    try:
        return math.exp(x)
    except OverflowError:
        raise ValueError(f"reference and rival: the {what} overflows float64 (exp({x:.4g})): the values are too far "
                         "apart for a ratio") from None


def paired(reference: Sequence[float], rival: Sequence[float], *, resamples: int = 10_000, seed: int = _STATS_SEED,
           lower_is_better: bool = True) -> dict[str, Any]:
    """Paired comparison of two methods' values on the same seeds.

    Args:
        reference: the reference method's value per seed (e.g. IAC's held-out error).
        rival: the rival's value on the same seeds, in the same order.
        resamples: bootstrap resamples of the interval.
        seed: seed of the resampling.
        lower_is_better: whether a lower value wins (errors; False for, e.g., scores).

    Returns:
        ``{"n": seeds, "reference_mean", "rival_mean", "ratio" (reference / rival means; None where the
        rival's mean is 0),
        "mean_difference" (rival - reference), "ci_low", "ci_high", "ci_excludes_zero",
        "reference_wins" (seeds where the reference is better), "ties"}``.

    Raises:
        ValueError: on sequences of different lengths, empty, or with non-finite values.

    Examples:
        >>> r = paired([1.0, 2.0, 3.0, 4.0], [2.0, 3.0, 4.0, 5.5], resamples=500)
        >>> r["mean_difference"], r["reference_wins"], r["ci_excludes_zero"]
        (1.125, 4, True)
    """
    a, b = _per_seed_pair(reference, rival, ("reference", "rival"), resamples)
    if not isinstance(lower_is_better, (bool, np.bool_)):
        raise TypeError(f"lower_is_better must be a bool, got {lower_is_better!r}")
    lower_is_better = bool(lower_is_better)
    sign = 1.0 if lower_is_better else -1.0
    g = _generator(seed)
    res = paired_comparison(sign * b, sign * a, statistic="mean", confidence=0.95, num_resamples=resamples, generator=g)
    diff = float(((b - a) * sign).mean())
    wins = int(((a < b) if lower_is_better else (a > b)).sum())
    ties = int((a == b).sum())
    lo, hi = float(res["ci_low"]), float(res["ci_high"])
    ratio = float(a.mean() / b.mean()) if float(b.mean()) != 0 else None
    if ratio is not None:
        _finite("ratio of means", ratio, "the")
    for name, v in (("reference mean", float(a.mean())), ("rival mean", float(b.mean())), ("mean difference", diff),
                    ("CI bound", lo), ("CI bound", hi)):
        _finite(name, v, "the")
    return {"n": len(a), "reference_mean": float(a.mean()), "rival_mean": float(b.mean()), "ratio": ratio,
            "mean_difference": diff, "ci_low": lo, "ci_high": hi, "ci_excludes_zero": bool(lo > 0 or hi < 0),
            "reference_wins": wins, "ties": ties}


def ratio_interval(numerator: Sequence[float], denominator: Sequence[float], *, resamples: int = 10_000,
                   seed: int = _STATS_SEED) -> dict[str, Any]:
    """A percentile bootstrap 95% interval, over seeds, of a ratio of means (e.g. active / offline).

    Seeds are resampled in pairs, so each resample keeps a seed's two values together.

    Args:
        numerator: one value per seed.
        denominator: the same seeds' values, in the same order (positive).
        resamples: bootstrap resamples.
        seed: seed of the resampling.

    Returns:
        ``{"ratio", "ci_low", "ci_high", "numerator_lower"}`` (the ratio of the means, its interval, and the
        seeds whose own ratio is below 1).

    Raises:
        ValueError: on sequences of different lengths, empty, non-finite, or a denominator <= 0.

    Examples:
        >>> r = ratio_interval([1.0, 2.0, 3.0], [2.0, 4.0, 6.0], resamples=200)
        >>> r["ratio"], r["ci_low"], r["ci_high"], r["numerator_lower"]
        (0.5, 0.5, 0.5, 3)
    """
    a, b = _per_seed_pair(numerator, denominator, ("numerator", "denominator"), resamples)
    if not bool((b > 0).all()):
        raise ValueError("the denominator must be > 0 on every seed")
    g = _generator(seed)
    idx = torch.randint(0, len(a), (resamples, len(a)), generator=g)
    r = a[idx].mean(1) / b[idx].mean(1)
    lo, hi = torch.quantile(r, torch.tensor([0.025, 0.975], dtype=torch.float64)).tolist()
    _finite("CI bound", lo, "the ratio's")
    _finite("CI bound", hi, "the ratio's")
    ratio = _finite("ratio of means", float(a.mean() / b.mean()), "the")
    return {"ratio": ratio, "ci_low": lo, "ci_high": hi, "numerator_lower": int((a / b < 1).sum())}


def geometric_ratio(reference: Sequence[float], rival: Sequence[float], *, resamples: int = 10_000,
                    seed: int = _STATS_SEED) -> dict[str, Any]:
    """The geometric mean over seeds of the per-seed ratio reference / rival, with a paired bootstrap 95% interval.

    A ratio of means (:func:`paired`'s ``"ratio"``) can rest on one seed where the rival does badly; the
    geometric mean of the per-seed ratios weighs every seed's ratio alike, so one seed at 4x the rival's
    usual error moves it by a tenth of that seed's log ratio, not by its share of the total error. The
    interval is :func:`torchrl.collectors.paired_comparison` on the log values (percentile bootstrap over
    seeds, seeded), mapped back to ratios.

    Args:
        reference: the reference method's value per seed (positive, e.g. held-out errors).
        rival: the rival's value on the same seeds, in the same order (positive).
        resamples: bootstrap resamples of the interval.
        seed: seed of the resampling.

    Returns:
        ``{"n", "geometric_mean_ratio", "ci_low", "ci_high", "ci_excludes_one", "median_ratio",
        "reference_lower"}`` (``reference_lower``: the seeds whose ratio is below 1).

    Raises:
        ValueError: on sequences of different lengths, empty, non-finite or not positive.

    Examples:
        >>> r = geometric_ratio([1.0, 1.0, 2.0, 1.0], [2.0, 2.0, 2.0, 8.0], resamples=500)
        >>> round(r["geometric_mean_ratio"], 4), r["median_ratio"], r["reference_lower"]
        (0.4204, 0.5, 3)
        >>> geometric_ratio([1.0], [0.0])
        Traceback (most recent call last):
        ...
        ValueError: reference and rival must be > 0 on every seed (a log ratio), got a value <= 0
    """
    a, b = _per_seed_pair(reference, rival, ("reference", "rival"), resamples)
    if not (bool((a > 0).all()) and bool((b > 0).all())):
        raise ValueError("reference and rival must be > 0 on every seed (a log ratio), got a value <= 0")
    g = _generator(seed)
    res = paired_comparison(b.log(), a.log(), statistic="mean", confidence=0.95, num_resamples=resamples, generator=g)
    lo, hi = _exp(-float(res["ci_high"]), "CI bound"), _exp(-float(res["ci_low"]), "CI bound")
    ratios = a / b
    geometric = _exp(float((a.log() - b.log()).mean()), "geometric mean ratio")
    median = _finite("median ratio", float(torch.quantile(ratios, 0.5)), "the")
    return {"n": len(a), "geometric_mean_ratio": geometric, "ci_low": lo, "ci_high": hi,
            "ci_excludes_one": bool(lo > 1.0 or hi < 1.0), "median_ratio": median,
            "reference_lower": int((ratios < 1).sum())}


def _reference(methods: Sequence[str]) -> str:
    return "active" if "active" in methods else methods[0]


def paired_statistics(curves: Mapping[str, Any], cfg: Any, table: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Paired comparisons of the reference method (``active`` if run) against each rival.

    Args:
        curves: :func:`curio.experiments._curves.learning_curves`' output.
        cfg: the experiment's config (its :meth:`stat_budgets`, ``bootstrap_resamples``).
        table: the run's Table 1 (``table1.json``'s dict) for the reference's error over the offline
            machine's and the consolidation's effect; None leaves those out.

    Returns:
        A JSON-ready dict: ``heldout`` (per budget, sector and rival: :func:`paired` of the
        curve's errors), ``final`` (the consolidated machines at the last push), ``shares``
        (per budget and sector of the command space: the cumulative share of the reference
        and of each rival, paired), ``consolidation`` and ``over_offline`` (the reference's Avg SSE on
        D_0 u D_1 over the offline machine's: :func:`ratio_interval` over seeds).
    """
    methods = list(curves["methods"])
    ref = _reference(methods)
    rivals = [m for m in methods if m != ref]
    points = list(curves["points"])
    budgets = [b for b in cfg.stat_budgets() if b in points]
    n_res = int(cfg.bootstrap_resamples)
    out: dict[str, Any] = {"reference": ref, "rivals": rivals, "budgets": budgets, "seeds": list(curves["seeds"]),
                           "scenario": curves["scenario"], "heldout": {}, "final": {}, "shares": {},
                           "note": "mean_difference = rival - reference (positive: the reference is better); "
                                   "95% percentile bootstrap CI over seeds (paired); reference_wins: seeds where "
                                   "the reference's error is lower (share: higher for learnable, lower otherwise)"}
    for b in budgets:
        k = points.index(b)
        out["heldout"][str(b)] = {
            s: {r: paired([v[k] for v in curves["heldout"][ref][s]["per_seed"]],
                          [v[k] for v in curves["heldout"][r][s]["per_seed"]], resamples=n_res) for r in rivals}
            for s in curves["sectors"]}
        out["shares"][str(b)] = {
            s: {r: paired([v[k] for v in curves["shares"][ref][s]["cumulative"]["per_seed"]],
                          [v[k] for v in curves["shares"][r][s]["cumulative"]["per_seed"]], resamples=n_res,
                          lower_is_better=s != "learnable") for r in rivals}
            for s in curves["space_sectors"]}
    if getattr(cfg, "consolidate_epochs", 0) and curves.get("final") and all(curves["final"].get(m) for m in methods):
        # the consolidated machines (without a pass they are the last curve point's, already compared above)
        out["final"] = {s: {r: paired(curves["final"][ref][s], curves["final"][r][s], resamples=n_res) for r in rivals}
                        for s in curves["sectors"]}
    if table is not None:
        out["consolidation"] = _consolidation(table, methods, n_res)
        rows = table.get("per_seed") or []
        if rows and all(ref in r and "offline" in r for r in rows):
            out["over_offline"] = {"method": ref, **ratio_interval(
                [r[ref]["avg_sse"] for r in rows], [r["offline"]["avg_sse"] for r in rows], resamples=n_res)}
    return out


def _consolidation(table: Mapping[str, Any], methods: Sequence[str], n_res: int) -> dict[str, Any]:
    """Held-out error of each machine consolidated against the same machine not consolidated (paired by seed)."""
    res = {}
    for m in methods:
        rows = [r[m] for r in table["per_seed"]]
        if not all("before_consolidation" in r for r in rows):
            continue
        res[m] = paired([r["heldout_avg_sse"] for r in rows], [r["before_consolidation"]["heldout_avg_sse"] for r in rows],
                        resamples=n_res)
        res[m]["note"] = "reference: consolidated; rival: not consolidated (positive difference: consolidation helps)"
    return res


def format_paired(p: Mapping[str, Any]) -> str:
    """One :func:`paired` comparison on a line: the two means, their ratio, the difference with its 95% CI
    (``*``: it excludes 0) and the reference's wins.

    Examples:
        >>> print(format_paired(paired([1.0, 2.0, 3.0, 4.0], [2.0, 3.0, 4.0, 5.5], resamples=500)))
        2.50000 vs 3.62500 (ratio 0.690); diff +1.12500 [+1.00000, +1.37500] *; wins 4/4
    """
    ratio = "undefined" if p["ratio"] is None else f"{p['ratio']:.3f}"
    return (f"{p['reference_mean']:.5f} vs {p['rival_mean']:.5f} (ratio {ratio}); diff {p['mean_difference']:+.5f} "
            f"[{p['ci_low']:+.5f}, {p['ci_high']:+.5f}]{' *' if p['ci_excludes_zero'] else ''}; wins {p['reference_wins']}/{p['n']}")



def format_statistics(stats: Mapping[str, Any]) -> str:
    """The paired statistics as a markdown table (``*``: the 95% CI of the difference excludes 0)."""
    ref = stats["reference"]
    lines = [f"### Paired comparisons: {ref} against each rival ({stats['scenario']} scenario, seeds {stats['seeds']})", "",
             "Held-out Avg SSE of the machine before consolidation, reference vs rival; diff = rival - reference "
             "(positive: the reference is better), 95% bootstrap CI; `*`: the CI excludes 0.", "",
             "| pushes | held-out part | rival | reference vs rival (ratio); diff [95% CI]; wins |", "| --- | --- | --- | --- |"]
    for b, by_sector in stats["heldout"].items():
        for s, by_rival in by_sector.items():
            for r, p in by_rival.items():
                lines.append(f"| {b} | {s} | {r} | {format_paired(p)} |")
    if stats.get("final"):
        for s, by_rival in stats["final"].items():
            for r, p in by_rival.items():
                lines.append(f"| last, consolidated | {s} | {r} | {format_paired(p)} |")
    if stats.get("shares") and stats["scenario"] != "paper":
        lines += ["", "Share of the pushes so far in each sector of the command space (reference vs rival; diff "
                  "and wins: lower share is better, but higher for the learnable sector).", "",
                  "| pushes | sector | rival | reference vs rival; diff [95% CI]; wins |", "| --- | --- | --- | --- |"]
        for b, by_sector in stats["shares"].items():
            for s, by_rival in by_sector.items():
                for r, p in by_rival.items():
                    lines.append(f"| {b} | {s} | {r} | {format_paired(p)} |")
    if stats.get("consolidation"):
        lines += ["", "Consolidation on the held-out pushes (consolidated vs not; positive diff: it helps).", "",
                  "| machine | consolidated vs not; diff [95% CI]; wins |", "| --- | --- |"]
        for m, p in stats["consolidation"].items():
            lines.append(f"| {m} | {format_paired(p)} |")
    if stats.get("over_offline"):
        r = stats["over_offline"]
        lines += ["", f"{r['method']} / offline, Avg SSE on D0 u D1: {r['ratio']:.3f} [95% CI {r['ci_low']:.3f}, "
                  f"{r['ci_high']:.3f}]; {r['method']} lower on {r['numerator_lower']}/{len(stats['seeds'])} seeds"]
    return "\n".join(lines)



def write_statistics(stats: Mapping[str, Any], out: str | Path) -> list[Path]:
    """Write ``statistics.json`` and ``statistics.md`` (the table of :func:`format_statistics`) to ``out``.

    Raises:
        ValueError: a number in ``stats`` is not finite (named; nothing is written).
    """
    out = Path(out)
    text = finite_json(dict(stats), str(out / "statistics.json"))
    return [atomic_write_text(out / "statistics.json", text),
            atomic_write_text(out / "statistics.md", format_statistics(stats) + "\n")]
