"""How fast a curiosity run's held-out error falls with the pushes spent in a sector.

Reads a run folder of ``curiosity_collect.py`` (its ``curves.csv`` and
``sector_shares.csv``) and, for each method, pairs every seed's held-out error
on one sector (``--sector``, default the learnable part) at each budget of at
least ``--min-pushes`` with the number of pushes that seed's loop had spent in
that sector by then. A least-squares line of log error against log pushes
gives each method's exponent ``b`` (error ~ pushes^b; a 95 % bootstrap
interval over seeds). At budget ``--at`` it sets a method's pushes in the
sector beside a baseline's and says what the error ratio a target asks for
(``--target``) would need: ``(target)^(1/b)`` times the baseline's pushes.
This is what allocation alone can buy: with ``b`` near 0, sending more
pushes to the sector cannot lower its error much, whichever interest model
sends them. Writes RUN/learning_vs_data.json.

It also bounds the avoidance target: the least share of its first
``--avoid-at`` pushes that an interest model of IAC's family (one region
until its first split at ``kappa + 1`` samples, so every choice before is
uniform; a random command with probability ``epsilon``) could put in
``--avoid-sector``, against the baseline's share, and the share of its greedy
choices after the first split that ``--share-target`` allows and each method
spent there.

    python scripts/learning_vs_data.py --run runs/distractor10n
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from curio._cli import check_fields, parse_config
from curio._io import atomic_write_json


@dataclasses.dataclass
class LearningVsDataConfig:
    """Fit held-out error against pushes in a sector, per method.

    Attributes:
        run: the run folder of ``curiosity_collect.py`` (with curves.csv and sector_shares.csv).
        sector: the sector whose held-out error and push count are paired.
        min_pushes: the smallest budget used in the fit (the early budgets mostly measure D_0).
        method: the method compared at ``at``.
        baseline: the method it is compared with.
        at: the budget of the comparison.
        target: the error ratio (method / baseline) the comparison asks about.
        epsilon: the interest models' share of random choices (the bound on what any of them could send).
        avoid_sector: the sector of the avoidance bound.
        avoid_at: the budget of the avoidance bound (the issue's: the first 100 pushes).
        share_target: the share ratio (method / baseline) the avoidance target asks for.
        resamples: bootstrap resamples over seeds for the exponents' intervals.
        seed: seed of the bootstrap.
        out: the JSON file ('' : RUN/learning_vs_data.json).
    """

    run: str = "runs/curiosity"
    sector: str = "learnable"
    min_pushes: int = 100
    method: str = "active"
    baseline: str = "random_regions"
    at: int = 300
    target: float = 0.85
    epsilon: float = 0.3
    avoid_sector: str = "unlearnable"
    avoid_at: int = 100
    share_target: float = 0.5
    resamples: int = 2000
    seed: int = 0
    out: str = ""


def _read(path: Path, sector: str, kind: str | None) -> dict[tuple[str, str], dict[int, float]]:
    """{(method, seed column): {pushes: value}} of one CSV's rows for ``sector``.

    With ``kind`` (sector_shares.csv) the value is a share of the pushes so far, returned as a count
    (share * pushes); without (curves.csv), the held-out error as it is.
    """
    if not path.is_file():
        raise FileNotFoundError(f"--run: {path} is missing (is it a run folder of curiosity_collect.py?)")
    out: dict[tuple[str, str], dict[int, float]] = defaultdict(dict)
    with path.open(newline="") as f:
        for row in csv.DictReader(f):
            try:
                if row["sector"] != sector or (kind is not None and row["kind"] != kind):
                    continue
                pushes = int(row["pushes"])
                for key, value in row.items():
                    if key.startswith("seed_") and value not in ("", None):
                        v = float(value)
                        out[(row["method"], key)][pushes] = v * pushes if kind is not None else v
            except (KeyError, ValueError) as e:
                raise ValueError(f"--run: {path} has a malformed row ({e}): {row}") from None
    return out


def _slope(points: list[tuple[float, float]]) -> float:
    x = np.log([p for p, _ in points])
    y = np.log([e for _, e in points])
    dx = x - x.mean()
    if not (dx**2).sum() > 0:
        return math.nan
    return float((dx * (y - y.mean())).sum() / (dx**2).sum())


def analyse(cfg: LearningVsDataConfig) -> dict:
    run = Path(cfg.run)
    errors = _read(run / "curves.csv", cfg.sector, None)
    pushes = _read(run / "sector_shares.csv", cfg.sector, "cumulative")
    if not errors:
        raise ValueError(f"--sector: {run / 'curves.csv'} has no rows for sector {cfg.sector!r}")
    by_method: dict[str, dict[str, list[tuple[float, float]]]] = defaultdict(dict)
    at: dict[str, list[float]] = defaultdict(list)
    for (method, seed), curve in errors.items():
        counts = pushes.get((method, seed), {})
        pts = [(counts[p], e) for p, e in sorted(curve.items()) if p >= cfg.min_pushes and counts.get(p, 0) > 0 and e > 0]
        if pts:
            by_method[method][seed] = pts
        if cfg.at in counts:
            at[method].append(counts[cfg.at])
    for name in (cfg.method, cfg.baseline):
        if name not in by_method:
            raise ValueError(f"--method/--baseline: {name!r} is not in the run (it has {sorted(by_method)})")
    rng = np.random.default_rng(cfg.seed)
    result: dict = {"config": dataclasses.asdict(cfg), "methods": {}}
    for method, seeds in sorted(by_method.items()):
        names = sorted(seeds)
        slope = _slope([pt for s in names for pt in seeds[s]])
        boot = []
        for _ in range(cfg.resamples):
            pick = rng.integers(0, len(names), len(names))
            boot.append(_slope([pt for i in pick for pt in seeds[names[i]]]))
        boot = np.array([b for b in boot if math.isfinite(b)])
        lo, hi = (np.quantile(boot, [0.025, 0.975]).tolist() if len(boot) else [math.nan, math.nan])
        result["methods"][method] = {
            "seeds": len(names), "points": sum(len(v) for v in seeds.values()),
            "exponent": slope, "exponent_ci": [lo, hi],
            f"pushes_in_sector_at_{cfg.at}": float(np.mean(at[method])) if at[method] else None,
        }
    m, b = (result["methods"][k][f"pushes_in_sector_at_{cfg.at}"] for k in (cfg.method, cfg.baseline))
    if m is None or b is None:
        raise ValueError(f"--at: budget {cfg.at} is not in {run / 'sector_shares.csv'} for both methods")
    ideal = cfg.at * (1 - cfg.epsilon) + cfg.epsilon * b
    comparison = {"method_pushes": m, "baseline_pushes": b, "data_ratio": m / b,
                  "most_pushes_any_model_could_send": ideal, "by_exponent": {}}
    for name in (cfg.method, cfg.baseline):
        e = result["methods"][name]["exponent"]
        comparison["by_exponent"][name] = {
            "exponent": e,
            "error_ratio_this_data_ratio_buys": (m / b) ** e,
            "error_ratio_the_most_could_buy": (ideal / b) ** e,
            "data_ratio_the_target_needs": cfg.target ** (1 / e) if e < 0 else math.inf,
        }
    result["comparison"] = comparison
    result["avoidance"] = _avoidance(cfg, run)
    return result


def _avoidance(cfg: LearningVsDataConfig, run: Path) -> dict:
    """The least share of the first ``avoid_at`` pushes an IAC-family model could put in ``avoid_sector``."""
    try:
        kappa = json.loads((run / "config.json").read_text())["config"]["kappa"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"--run: {run / 'config.json'} gives no kappa ({type(e).__name__}: {e})") from None
    if isinstance(kappa, bool) or not isinstance(kappa, int) or kappa < 2:
        raise ValueError(f"--run: {run / 'config.json'} has kappa {kappa!r}, not an int >= 2")
    counts = _read(run / "sector_shares.csv", cfg.avoid_sector, "cumulative")
    n, k, eps = cfg.avoid_at, kappa + 1, cfg.epsilon
    if n <= k:
        raise ValueError(f"--avoid-at: {n} pushes end before the first split (kappa + 1 = {k})")
    per_seed: dict[str, list[float]] = defaultdict(list)
    for (method, _), by_pushes in counts.items():
        if n in by_pushes:
            per_seed[method].append(by_pushes[n] / n)
    share = {m: float(np.mean(v)) for m, v in per_seed.items()}
    if cfg.baseline not in share:
        raise ValueError(f"--avoid-at: budget {n} of sector {cfg.avoid_sector!r} is not in {run / 'sector_shares.csv'} for {cfg.baseline!r}")
    u = share[cfg.baseline]
    if not u > 0:
        raise ValueError(f"--avoid-sector: {cfg.baseline!r} spent no pushes in {cfg.avoid_sector!r} by {n}: no ratio")

    def greedy(s: float) -> float:  # the share of greedy choices after the first split in the sector, for a total share s
        return (s * n - k * u - (n - k) * eps * u) / ((n - k) * (1 - eps)) if eps < 1 else math.nan

    least = (k + (n - k) * eps) * u / n
    return {
        "sector": cfg.avoid_sector, "pushes": n, "kappa": kappa, "uniform_pushes_before_the_first_split": k,
        "baseline_share": u, "least_share": least, "least_ratio": least / u,
        "greedy_share_the_target_allows": greedy(cfg.share_target * u),
        "methods": {m: {"share": v, "ratio": v / u, "greedy_share": greedy(v)} for m, v in sorted(share.items())},
    }


def main(argv: list[str] | None = None) -> None:
    cfg = parse_config(LearningVsDataConfig, argv, description=__doc__.split("\n")[0])
    check_fields(cfg, {"min_pushes": "int>=1", "at": "int>=1", "target": "num>0", "epsilon": "frac", "resamples": "int>=1",
                       "seed": "int>=0", "sector": "choice:learnable|unlearnable|trivial|all", "avoid_at": "int>=1",
                       "share_target": "num>0", "avoid_sector": "choice:learnable|unlearnable|trivial"})
    result = analyse(cfg)
    print(f"held-out error on the {cfg.sector} part against pushes spent in it (budgets >= {cfg.min_pushes}):")
    print(f"{'method':<18}{'seeds':>6}{'exponent b':>12}{'95% CI':>20}{f'pushes at {cfg.at}':>16}")
    for name, r in result["methods"].items():
        lo, hi = r["exponent_ci"]
        n = r[f"pushes_in_sector_at_{cfg.at}"]
        print(f"{name:<18}{r['seeds']:>6}{r['exponent']:>12.3f}{f'[{lo:.3f}, {hi:.3f}]':>20}"
              f"{'' if n is None else f'{n:.1f}':>16}")
    c = result["comparison"]
    ideal = c["most_pushes_any_model_could_send"]
    print(f"at {cfg.at} pushes {cfg.method} has {c['data_ratio']:.2f}x {cfg.baseline}'s pushes in the sector; "
          f"the most any interest model with epsilon {cfg.epsilon} could send: {ideal:.1f} "
          f"({ideal / c['baseline_pushes']:.2f}x)")
    for name, r in c["by_exponent"].items():
        print(f"  by {name}'s exponent ({r['exponent']:.3f}): {cfg.method}'s pushes buy an error ratio of "
              f"{r['error_ratio_this_data_ratio_buys']:.3f}, the most {r['error_ratio_the_most_could_buy']:.3f}; "
              f"a ratio of {cfg.target} needs {r['data_ratio_the_target_needs']:.2f}x the pushes")
    a = result["avoidance"]
    print(f"share of the first {a['pushes']} pushes in the {a['sector']} sector (the first {a['uniform_pushes_before_the_first_split']} "
          f"uniform, then epsilon {cfg.epsilon} random): {cfg.baseline} {a['baseline_share']:.3f}; the least an IAC-family model "
          f"could reach {a['least_share']:.3f} ({a['least_ratio']:.2f}x); a ratio of {cfg.share_target} allows "
          f"{a['greedy_share_the_target_allows']:.3f} of the greedy choices after the first split there")
    for name, r in a["methods"].items():
        print(f"  {name:<18} share {r['share']:.3f} ({r['ratio']:.2f}x), greedy choices there {r['greedy_share']:.3f}")
    atomic_write_json(cfg.out or Path(cfg.run) / "learning_vs_data.json", result)


if __name__ == "__main__":
    main(sys.argv[1:])
