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

Where the run folder holds its loops' results (a run of ``curiosity_collect.py``,
not only its CSVs), it also sets, start position by start position of the
sector, how many pushes ``--method`` and ``--baseline`` made there by ``--at``
against their held-out error there at ``--at``, and how narrowly each spread a
position's pushes over the direction theta: the share of them in the most
visited fifth of the theta range (uniform choice: about 0.2 plus the
sampling spread of a few pushes). This is where the pushes went *within* the
sector, which the exponent's fit cannot see. And it sets how far each
held-out push of the sector lies in theta from the nearest push at its start
position that the machine learned from (the loop's and D_0's): the share of
held-out pushes and their error in bins of that gap, and the method's error
were its gaps the baseline's (and draws them: RUN/gaps.png).

    python scripts/learning_vs_data.py --run runs/distractor10n
"""

from __future__ import annotations

import os

if "MUJOCO_GL" not in os.environ and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ["MUJOCO_GL"] = "egl"  # headless: dm_control would otherwise try GLFW (set before curio.envs loads it)

import csv
import dataclasses
import json
import math
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from curio._checks import is_int
from curio._cli import check_fields, parse_config
from curio._io import atomic_write_json, check_file_path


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
        avoid_at: the budget of the avoidance bound (by default the first 100 pushes).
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
    in_run = sorted({method for method, _ in errors})
    for flag, name in (("--method", cfg.method), ("--baseline", cfg.baseline)):
        if name not in in_run:
            raise ValueError(f"{flag}: {name!r} is not in the run (it has {in_run})")
    for flag, name in (("--method", cfg.method), ("--baseline", cfg.baseline)):
        if name not in by_method:
            budgets = sorted({p for (method, _), curve in errors.items() if method == name for p in curve})
            raise ValueError(f"--min-pushes: {name!r} ({flag}) has no budget >= {cfg.min_pushes} with pushes in the "
                             f"{cfg.sector!r} sector and an error > 0 to fit (its budgets: {budgets})")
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
            # an error that does not fall with data (exponent >= 0) reaches no ratio below 1: None, not infinity
            "data_ratio_the_target_needs": cfg.target ** (1 / e) if e < 0 else None,
        }
    result["comparison"] = comparison
    result["avoidance"] = _avoidance(cfg, run)
    loops = _loops_at(cfg, run)
    result["coverage"] = None if loops is None else _coverage(cfg, run, loops)
    result["gaps"] = None if loops is None else _gaps(cfg, run, loops)
    return result


THETA_BINS = 5  # the fifths of the theta range of the coverage's concentration


def _loops_at(cfg: LearningVsDataConfig, run: Path) -> dict | None:
    """The run's config and, for ``cfg.method`` and ``cfg.baseline`` on every seed, the finished loop and its
    held-out errors at ``cfg.at``: ``{"cfg", "methods", "loops": {(method, seed): (result, errors)}}``, each loop
    read once. None when the folder holds no loop results (only the CSVs)."""
    if not (run / "heldout").is_dir():
        return None
    from curio.experiments import load_config, load_loop_result

    run_cfg = load_config(run)
    methods = list(dict.fromkeys((cfg.method, cfg.baseline)))
    loops = {}
    for m in methods:
        for seed in run_cfg.seed_list:
            r = load_loop_result(run, m, seed)
            points = r["curve"]["pushes"].tolist()
            if cfg.at not in points:
                raise ValueError(f"--at: {cfg.at} is not a point of the learning curves of {run} (they are {points})")
            loops[(m, seed)] = (r, r["curve"]["heldout_sse"][points.index(cfg.at)].double().numpy())
    return {"cfg": run_cfg, "methods": methods, "loops": loops}


def _coverage(cfg: LearningVsDataConfig, run: Path, loops: dict) -> dict:
    """Per start position of ``cfg.sector``: pushes by ``cfg.at``, held-out error at ``cfg.at`` and theta concentration."""
    from curio.envs import ALL_START_POSITIONS, THETA_RANGE_DEG, load_dataset
    from curio.experiments import push_positions

    run_cfg, methods = loops["cfg"], loops["methods"]
    positions = ALL_START_POSITIONS if cfg.sector == "all" else run_cfg.scenario_spec().positions(cfg.sector)
    test_positions = np.array(push_positions(load_dataset(run / "heldout")))
    per: dict[str, dict[int, dict[str, list[float]]]] = {
        m: {q: {"pushes": [], "error": [], "top_fifth": []} for q in positions} for m in methods}
    for m in methods:
        for seed in run_cfg.seed_list:
            r, errors = loops["loops"][(m, seed)]
            history = r["history"][:cfg.at]
            for q in positions:
                thetas = [h["theta_deg"] for h in history if h["position"] == q]
                rec = per[m][q]
                rec["pushes"].append(len(thetas))
                here = test_positions == q
                if here.any():
                    rec["error"].append(float(errors[here].mean()))
                if thetas:
                    counts = np.histogram(thetas, bins=THETA_BINS, range=THETA_RANGE_DEG)[0]
                    rec["top_fifth"].append(float(counts.max() / len(thetas)))
    table: dict[str, dict] = {}
    for q in positions:
        row: dict = {"test_pushes": int((test_positions == q).sum())}
        for m in methods:
            rec = per[m][q]
            row[m] = {k: (float(np.mean(v)) if v else None) for k, v in rec.items()}
        a, b = (row[m]["error"] for m in (cfg.method, cfg.baseline))
        row["error_ratio"] = a / b if a is not None and b else None
        table[str(q)] = row
    return {"sector": cfg.sector, "at": cfg.at, "theta_bins": THETA_BINS, "seeds": run_cfg.seed_list, "positions": table}


GAP_EDGES_DEG = (2.0, 5.0)  # the bins of a held-out push's gap: <= 2 degrees, (2, 5], > 5 (or no push at its position)


def _commands(pushes) -> np.ndarray:
    """(start position, theta in degrees) of each push [N, T], from its first action."""
    from curio.envs import action_to_command

    return np.array([action_to_command(a, None) for a in pushes["action"][:, 0].numpy()], dtype=float).reshape(-1, 2)


def _gaps(cfg: LearningVsDataConfig, run: Path, loops: dict) -> dict:
    """How far each held-out push of ``cfg.sector`` lies, in theta, from the nearest push its machine learned from.

    A held-out push's gap is the least |theta difference| to a push at its start position among the loop's
    first ``cfg.at`` pushes and the seed's D_0 (which the region models replay); infinite where there is none.
    Per method, pooled over seeds: the share of held-out pushes and their mean error in each bin of
    :data:`GAP_EDGES_DEG`, and the method's mean error were its gaps distributed as the baseline's (its
    per-bin errors weighted by the baseline's shares).
    """
    from curio.envs import load_dataset

    run_cfg, methods = loops["cfg"], loops["methods"]
    test = _commands(load_dataset(run / "heldout"))
    if cfg.sector == "all":
        mask = np.ones(len(test), bool)
    else:
        sector = set(run_cfg.scenario_spec().positions(cfg.sector))
        mask = np.array([int(q) in sector for q in test[:, 0]])
    edges = (-np.inf, *GAP_EDGES_DEG, np.inf)
    names = [f"<= {GAP_EDGES_DEG[0]:g}"] + [f"({a:g}, {b:g}]" for a, b in zip(GAP_EDGES_DEG, GAP_EDGES_DEG[1:])] + [
        f"> {GAP_EDGES_DEG[-1]:g}"]
    out: dict = {"sector": cfg.sector, "at": cfg.at, "bins_deg": names, "methods": {}}
    for m in methods:
        gaps, errs = [], []
        for seed in run_cfg.seed_list:
            r, errors = loops["loops"][(m, seed)]
            seen = np.concatenate([_commands(r["pushes"][:cfg.at]), _commands(load_dataset(run / f"seed_{seed}" / "d0"))])
            for i in np.flatnonzero(mask):
                here = seen[seen[:, 0] == test[i, 0], 1]
                # commands are whole degrees decoded from float32 actions: round off the decoding's 1e-6
                gaps.append(round(float(np.abs(here - test[i, 1]).min()), 3) if len(here) else math.inf)
                errs.append(float(errors[i]))
        gaps_a, errs_a = np.array(gaps), np.array(errs)
        which = np.digitize(gaps_a, edges[1:-1], right=True)  # 0: <= 2, 1: (2, 5], 2: > 5
        out["methods"][m] = {
            "held_out": int(len(gaps_a)), "mean_gap_finite": float(gaps_a[np.isfinite(gaps_a)].mean()) if np.isfinite(gaps_a).any() else None,
            "share": [float((which == b).mean()) for b in range(len(names))],
            "error": [float(errs_a[which == b].mean()) if (which == b).any() else None for b in range(len(names))],
            "mean_error": float(errs_a.mean()),
        }
    a, b = (out["methods"][m] for m in (cfg.method, cfg.baseline))
    if all(e is not None for e in a["error"]):
        reweighted = float(sum(s * e for s, e in zip(b["share"], a["error"])))
        out["method_error_with_the_baseline_gaps"] = reweighted
        out["ratio_with_the_baseline_gaps"] = reweighted / b["mean_error"]
    out["ratio"] = a["mean_error"] / b["mean_error"]
    return out


def _plot_gaps(gaps: dict, path: Path) -> Path:
    """gaps.png: per gap bin, each method's share of the held-out pushes and their mean error."""
    from matplotlib.figure import Figure

    from curio._io import atomic_write

    fig = Figure(figsize=(9, 3.6), layout="constrained")
    share_ax, error_ax = fig.subplots(1, 2)
    names = list(gaps["methods"])
    width = 0.8 / len(names)
    for j, m in enumerate(names):
        g = gaps["methods"][m]
        x = [i + (j - (len(names) - 1) / 2) * width for i in range(len(gaps["bins_deg"]))]
        share_ax.bar(x, g["share"], width, label=m)
        error_ax.bar(x, [e if e is not None else 0.0 for e in g["error"]], width, label=m)
    for ax, title in ((share_ax, "share of the held-out pushes"), (error_ax, "their mean held-out error (Avg SSE)")):
        ax.set_xticks(range(len(gaps["bins_deg"])), [f"{b} deg" for b in gaps["bins_deg"]])
        ax.set_title(title, fontsize=10)
    share_ax.legend(fontsize=8)
    fig.supxlabel("gap in theta to the nearest push learned from at the same start position (the loop's and D_0's)",
                  fontsize=9)
    fig.suptitle(f"{gaps['sector']} held-out pushes at {gaps['at']} pushes (pooled over seeds)", fontsize=10)
    return atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png"))


def _avoidance(cfg: LearningVsDataConfig, run: Path) -> dict:
    """The least share of the first ``avoid_at`` pushes an IAC-family model could put in ``avoid_sector``."""
    try:
        kappa = json.loads((run / "config.json").read_text())["config"]["kappa"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"--run: {run / 'config.json'} gives no kappa ({type(e).__name__}: {e})") from None
    if not is_int(kappa) or kappa < 2:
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
    from curio.experiments import MAX_RESAMPLES

    try:
        check_fields(cfg, {"min_pushes": "int>=1", "at": "int>=1", "target": "num>0", "epsilon": "frac",
                           "resamples": f"int>=1<={MAX_RESAMPLES}", "seed": "int>=0", "sector": "choice:learnable|unlearnable|trivial|all", "avoid_at": "int>=1",
                           "share_target": "num>0", "avoid_sector": "choice:learnable|unlearnable|trivial"})
        if cfg.baseline == cfg.method:
            raise ValueError(f"--baseline must differ from --method, got {cfg.method!r} for both")
        if cfg.out:
            check_file_path(cfg.out, "--out")
        check_file_path((Path(cfg.out).parent if cfg.out else Path(cfg.run)) / "gaps.png", "--out (its folder's gaps.png)")
        result = analyse(cfg)
    except (OSError, ValueError, TypeError) as e:
        sys.exit(f"learning_vs_data.py: error: {e}")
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
              f"a ratio of {cfg.target} " + (f"needs {r['data_ratio_the_target_needs']:.2f}x the pushes"
                                             if r["data_ratio_the_target_needs"] is not None else
                                             "is out of reach (the error does not fall with pushes)"))
    a = result["avoidance"]
    print(f"share of the first {a['pushes']} pushes in the {a['sector']} sector (the first {a['uniform_pushes_before_the_first_split']} "
          f"uniform, then epsilon {cfg.epsilon} random): {cfg.baseline} {a['baseline_share']:.3f}; the least an IAC-family model "
          f"could reach {a['least_share']:.3f} ({a['least_ratio']:.2f}x); a ratio of {cfg.share_target} allows "
          f"{a['greedy_share_the_target_allows']:.3f} of the greedy choices after the first split there")
    for name, r in a["methods"].items():
        print(f"  {name:<18} share {r['share']:.3f} ({r['ratio']:.2f}x), greedy choices there {r['greedy_share']:.3f}")
    cov = result["coverage"]
    if cov is None:
        print("coverage: the run folder holds no loop results (only its CSVs), so it is left out")
    else:
        print(f"by start position of the {cfg.sector} sector at {cfg.at} pushes (means over seeds; top fifth: the share of a "
              f"position's pushes in its most visited fifth of the theta range):")
        names = list(dict.fromkeys((cfg.method, cfg.baseline)))
        print(f"{'':>17}" + "".join(f"{m:>40}" for m in names))
        print(f"{'position':>8}{'held-out':>9}" + f"{'pushes':>20}{'error':>10}{'top fifth':>10}" * len(names)
              + f"{'error ratio':>13}")
        for q, row in cov["positions"].items():
            cells = ""
            for m in dict.fromkeys((cfg.method, cfg.baseline)):
                r = row[m]
                cells += (f"{r['pushes']:>20.1f}" + (f"{r['error']:>10.5f}" if r["error"] is not None else f"{'-':>10}")
                          + (f"{r['top_fifth']:>10.3f}" if r["top_fifth"] is not None else f"{'-':>10}"))
            ratio = row["error_ratio"]
            print(f"{q:>8}{row['test_pushes']:>9}{cells}{'' if ratio is None else f'{ratio:.3f}':>13}")
    gaps = result["gaps"]
    if gaps is not None:
        print(f"gaps in theta at {cfg.at} pushes: each held-out {cfg.sector} push's least |theta difference| to a push at its "
              "start position that the machine learned from (the loop's and D_0's), pooled over seeds:")
        print(f"{'method':<18}" + "".join(f"{'share ' + n:>16}{'error':>10}" for n in gaps["bins_deg"]) + f"{'all':>10}")
        for name, g in gaps["methods"].items():
            cells = "".join(f"{s:>16.3f}" + (f"{e:>10.5f}" if e is not None else f"{'-':>10}") for s, e in zip(g["share"], g["error"]))
            print(f"{name:<18}{cells}{g['mean_error']:>10.5f}")
        if "ratio_with_the_baseline_gaps" in gaps:
            print(f"  {cfg.method} / {cfg.baseline}: {gaps['ratio']:.3f}; with {cfg.baseline}'s gaps (its per-bin errors "
                  f"weighted by {cfg.baseline}'s shares): {gaps['ratio_with_the_baseline_gaps']:.3f}")
        figure = (Path(cfg.out).parent if cfg.out else Path(cfg.run)) / "gaps.png"
        print(f"  figure: {_plot_gaps(gaps, figure)}")
    atomic_write_json(cfg.out or Path(cfg.run) / "learning_vs_data.json", result)


if __name__ == "__main__":
    main(sys.argv[1:])
