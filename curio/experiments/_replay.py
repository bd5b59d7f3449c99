"""Learn a finished loop's pushes again: is a method's held-out error its pushes' doing, or their order's?

An interest model changes two things at once: *which* pushes the region
models learn from, and *when* (a greedy loop sends bursts of pushes to the
region of the highest progress). :func:`replay_loop` separates them. It gives
a finished loop's pushes to a fresh learner that chooses nothing (the
partition and training of every method, :class:`~curio.intrinsic.UniformInterest`
with IAC's partition), in the order the loop made them or shuffled, and
scores its ensemble on the run's held-out pushes. :func:`replay_pushes` does
so for every seed of some methods of a run and pairs the results by seed.

The replaying learner can also be the run's one-model learner (``learner="random"``:
every push trains the one model, which replays all pushes and all of D_0), to
see whether what a method's pushes are worth depends on the partition into
region models, and can take another split threshold or learning rate.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from curio._checks import is_int
from curio._engine import Engine
from curio._threads import torch_threads
from curio.envs import SECTORS, PushCommandSpace, load_dataset
from curio.experiments._data import push_positions
from curio.experiments._methods import interest_factory
from curio.experiments._run_folder import _check_run_methods, _load_loop, _map_jobs, _require_finished, load_config
from curio.experiments._seeds import stream_seed
from curio.experiments._stats import paired
from curio.intrinsic import RegionLearner
from curio.world_models import make_train_config

__all__ = ["REPLAY_LEARNERS", "ORDERS", "replay_loop", "replay_pushes"]

ORDERS: tuple[str, ...] = ("recorded", "shuffled")
"""The orders of a replay: the loop's own, or a permutation seeded by (seed, method)."""

REPLAY_LEARNERS: tuple[str, ...] = ("random_regions", "random")
"""The learners that replay (they choose nothing): the run's ``random_regions`` learner (IAC's partition, a
model per leaf region) or its ``random`` one (one model for the whole command space)."""

_LEARNER = REPLAY_LEARNERS[0]  # the default


def _check_sectors(sectors: tuple[str, ...] | None) -> tuple[str, ...] | None:
    if sectors is None:
        return None
    if isinstance(sectors, str) or not isinstance(sectors, (tuple, list)) or not sectors or any(
            s not in SECTORS for s in sectors):
        raise ValueError(f"sectors must be None (every push) or a non-empty subset of {list(SECTORS)}, got {sectors!r}")
    return tuple(dict.fromkeys(sectors))


def _check_scenario_sectors(sectors: tuple[str, ...] | None, scenario: Any) -> None:
    """Refuse a sector the run's scenario does not have (the paper's has only learnable pushes)."""
    if sectors is None:
        return
    has = [s for s in SECTORS if scenario.positions(s)]
    missing = [s for s in sectors if s not in has]
    if missing:
        raise ValueError(f"sectors: the run's {scenario.name!r} scenario has no {' or '.join(map(repr, missing))} sector "
                         f"(it has {has}), got {list(sectors)!r}")


def _check_overrides(kappa: int | None, learner: str, lr: float | None) -> None:
    if kappa is not None and (not is_int(kappa) or kappa < 2):
        raise ValueError(f"kappa must be None (the run's) or an int >= 2, got {kappa!r}")
    if learner not in REPLAY_LEARNERS:
        raise ValueError(f"learner must be one of {list(REPLAY_LEARNERS)}, got {learner!r}")
    if kappa is not None and learner == "random":
        raise ValueError("kappa is the partition's split threshold: the 'random' learner (one model) has none")
    if lr is not None and (isinstance(lr, bool) or not isinstance(lr, (int, float)) or not 0 < lr <= 1):
        raise ValueError(f"lr must be None (the run's) or a float in (0, 1], got {lr!r}")


@torch_threads(1)
def replay_loop(out: str | Path, method: str, seed: int, *, order: str = "recorded",
                sectors: tuple[str, ...] | None = None, kappa: int | None = None,
                learner: Literal["random_regions", "random"] = "random_regions", lr: float | None = None,
                allow_no_pushes: bool = False) -> dict[str, Any]:
    """A finished loop's pushes learned again by a learner that does not choose, scored on the held-out pushes.

    The learner is by default the run's ``random_regions`` learner (IAC's
    partition rule, the run's updates per push, batch size, learning rate and
    D_0 replay) with its own seed, so two replays of a loop differ only by the
    order of the pushes; its ensemble is scored before any consolidation, as
    the learning curves are. Deterministic: the same call gives the same errors.

    Args:
        out: a finished run folder of :func:`~curio.experiments.run_curiosity_experiment`.
        method: one of the run's methods, whose pushes are replayed.
        seed: one of the run's seeds.
        order: ``"recorded"`` (the loop's order) or ``"shuffled"`` (a permutation seeded by seed and method).
        sectors: replay only the pushes from these sectors of the run's scenario (None: all of them), e.g.
            ``("learnable",)`` to see what a method's pushes there are worth without the others.
        kappa: the replaying learner's split threshold instead of the run's (None: the run's); a larger one
            lets each region model replay more of the pushes (a leaf holds at most ``kappa``).
        learner: ``"random_regions"`` (a model per leaf region of IAC's partition) or ``"random"`` (one model that
            learns every push and replays all of them and all of D_0), the run's learner of that method.
        lr: the replaying learner's learning rate instead of the run's (None: the run's).
        allow_no_pushes: replay a loop that made no push in ``sectors`` (it then learns nothing) instead of
            refusing it; :func:`replay_pushes` does, to keep every seed's pair.

    Returns:
        ``{"method", "seed", "order", "sectors", "pushes" (how many were replayed), "heldout_sse": [N_test]
        floats (in the order of out/heldout), "loop_heldout_sse": the loop's own errors at its last curve
        point, "n_regions", "learner", "lr", "kappa"}`` and, for each held-out push, what the model that
        predicts it learned from: ``"heldout_region"`` (its leaf), ``"heldout_region_pushes"`` (the replayed
        pushes in that leaf), ``"heldout_region_prior"`` (the D_0 pushes in it that the leaf replays) and
        ``"heldout_lineage_pushes"`` (the replayed pushes that trained the leaf's model or the models it was
        copied from: each was followed by the run's updates per push).

    Raises:
        ValueError: ``method``, ``seed``, ``order``, ``sectors`` or ``learner`` is not one of the run's /
            :data:`ORDERS` / :data:`curio.envs.SECTORS` / :data:`REPLAY_LEARNERS`; ``sectors`` names a sector the
            run's scenario does not have or holds none of the loop's pushes; ``kappa`` or ``lr`` is out of range, or
            ``kappa`` is given to the ``"random"`` learner.
        FileNotFoundError: no run at ``out``, or the loop has not finished.
    """
    out = Path(out)
    if order not in ORDERS:
        raise ValueError(f"order must be one of {list(ORDERS)}, got {order!r}")
    sectors = _check_sectors(sectors)
    _check_overrides(kappa, learner, lr)
    if not isinstance(allow_no_pushes, bool):
        raise TypeError(f"allow_no_pushes must be a bool, got {allow_no_pushes!r}")
    cfg, model, test, result, _, _ = _load_loop(out, method, seed)  # the offline model and held-out set, read once
    pushes = result["pushes"]
    index = np.arange(int(pushes.batch_size[0]))
    if sectors is not None:
        scenario = cfg.scenario_spec()
        _check_scenario_sectors(sectors, scenario)
        index = np.array([i for i, p in enumerate(push_positions(pushes)) if scenario.sector(p) in sectors], dtype=int)
        if len(index) == 0 and not allow_no_pushes:
            raise ValueError(f"sectors {list(sectors)!r} hold none of the pushes of the {method} loop of seed {seed} in "
                             f"out={str(out)!r}: nothing to replay")
    if order == "shuffled":
        index = index[np.random.RandomState(stream_seed(seed, "replay_order", method, bits=32)).permutation(len(index))]
    model = model.to(cfg.device)
    d0 = load_dataset(out / f"seed_{seed}" / "d0")
    options = cfg.learner_options(learner)
    if kappa is not None:
        options = dataclasses.replace(options, kappa=kappa)
    lr_used = cfg.lr if lr is None else float(lr)
    replayer = RegionLearner(model, PushCommandSpace(), options, make_train_config("default", lr=lr_used),
                             prior=d0, seed=stream_seed(seed, "replay_learner", method), interest=interest_factory(learner, floor=cfg.floor))
    for i in index:
        replayer.observe(pushes[int(i)])
    ensemble = replayer.ensemble()
    errors = ensemble.sequence_errors(test).detach().to("cpu", torch.float64)
    return {**_coverage(replayer, ensemble.regions_of(test).tolist()), "method": method, "seed": seed, "order": order,
            "sectors": None if sectors is None else list(sectors), "pushes": int(len(index)),
            "kappa": None if learner == "random" else options.kappa, "heldout_sse": errors.tolist(),
            "loop_heldout_sse": result["curve"]["heldout_sse"][-1].tolist(), "n_regions": len(replayer.models),
            "learner": learner, "lr": lr_used}


_COVERAGE = ("region", "region_pushes", "region_prior", "lineage_pushes")  # replay_loop's "heldout_<k>" lists


def _coverage(learner: RegionLearner, leaves: list[int]) -> dict[str, list[int]]:
    """What the model of each held-out push's leaf learned from (see :func:`replay_loop`)."""
    trained = Counter(int(r["region"]) for r in learner.history)  # the leaf that held each push after it came

    def lineage(leaf: int) -> int:
        total, node = 0, leaf
        while node is not None:
            total += trained[node]
            node = learner.iac.node(node).parent
        return total

    def held(leaf: int) -> tuple[int, int]:
        everything = learner.region_pushes(leaf)  # its buffer, then the prior pushes it replays
        own = len(learner.buffers[leaf])
        return own, (0 if everything is None else int(everything.batch_size[0])) - own

    sizes = {leaf: (*held(leaf), lineage(leaf)) for leaf in set(leaves)}
    return {"heldout_region": [int(r) for r in leaves],
            "heldout_region_pushes": [sizes[r][0] for r in leaves],
            "heldout_region_prior": [sizes[r][1] for r in leaves],
            "heldout_lineage_pushes": [sizes[r][2] for r in leaves]}


def _job(args: tuple) -> dict[str, Any]:
    out, method, seed, order, sectors, kappa, learner, lr = args
    # a loop that made no push in the sectors is one of the pairs (its replay learns nothing); all of them: refused below
    return replay_loop(out, method, seed, order=order, sectors=sectors, kappa=kappa, learner=learner, lr=lr,
                       allow_no_pushes=True)


def replay_pushes(
    out: str | Path,
    *,
    methods: list[str] | None = None,
    orders: tuple[str, ...] = ORDERS,
    sectors: tuple[str, ...] | None = None,
    kappa: int | None = None,
    learner: Literal["random_regions", "random"] = "random_regions",
    lr: float | None = None,
    engine: Engine | None = None,
    workers: int | None = None,
    resamples: int = 10_000,
    progress: bool = True,
) -> dict[str, Any]:
    """:func:`replay_loop` for every seed of some methods and orders of a finished run, paired by seed.

    Args:
        out: the finished run folder.
        methods: the run's methods to replay (default: ``active`` and ``random_regions``, those of them the run has).
        orders: the orders to replay in (some of :data:`ORDERS`).
        sectors: replay only the pushes from these sectors (None: all; see :func:`replay_loop`).
        kappa: the replaying learner's split threshold (None: the run's; see :func:`replay_loop`).
        learner: the learner that replays (one of :data:`REPLAY_LEARNERS`; see :func:`replay_loop`).
        lr: the replaying learner's learning rate (None: the run's; see :func:`replay_loop`).
        engine: where the replays run (default: the local pool of ``workers`` processes).
        workers: processes of the default pool (default: all cores).
        resamples: bootstrap resamples of the paired intervals.
        progress: show a progress bar.

    Returns:
        ``{"run", "scenario", "seeds", "rows": [per replay: method, seed, order, the held-out error of each part
        and the loop's own, and per part the leaves that predict its held-out pushes and, averaged over those
        pushes, their leaf's replayed pushes, D_0 pushes and lineage's pushes (see :func:`replay_loop`)],
        "means": {part: {"method/order": mean}}, "coverage": {part: {"method/order": {"leaves", "region_pushes",
        "region_prior", "lineage_pushes"}}} (means over seeds), "comparisons": {part: {name: paired}}}``.
        The comparisons (:func:`~curio.experiments.paired`, diff = second - first, so positive: the first is
        better): each method's shuffled against its recorded order, the loop's own error against its recorded
        replay, and, per order, the first method against each other.

    Raises:
        ValueError: on methods, orders or a learner that are not the run's / :data:`ORDERS` / :data:`REPLAY_LEARNERS`,
            sectors the run's scenario does not have (or that hold none of a loop's pushes), or an out-of-range
            ``kappa`` or ``lr``.
        FileNotFoundError: a loop has not finished.
    """
    out = Path(out)
    cfg = load_config(out)
    if methods is None:
        methods = [m for m in ("active", _LEARNER) if m in cfg.methods]
    methods = _check_run_methods(cfg, list(dict.fromkeys(methods)))
    if isinstance(orders, str) or not orders or any(o not in ORDERS for o in orders):
        raise ValueError(f"orders must be a non-empty subset of {list(ORDERS)}, got {orders!r}")
    orders = tuple(dict.fromkeys(orders))
    sectors = _check_sectors(sectors)
    _check_overrides(kappa, learner, lr)
    _require_finished(out, cfg, methods)  # before any work
    scenario = cfg.scenario_spec()
    _check_scenario_sectors(sectors, scenario)
    test_sectors = np.array([scenario.sector(p) for p in push_positions(load_dataset(out / "heldout"))])
    parts = {"all": np.ones(len(test_sectors), bool)}
    if not scenario.is_paper:
        parts.update({s: test_sectors == s for s in SECTORS if (test_sectors == s).any()})
    jobs = [(str(out), m, s, o, sectors, kappa, learner, lr) for m in methods for o in orders for s in cfg.seed_list]
    raw = _map_jobs(_job, jobs, engine=engine, workers=workers, progress=progress, desc="replays")
    if sectors is not None and not any(r["pushes"] for r in raw):
        raise ValueError(f"sectors {list(sectors)!r} hold none of the pushes of the loops of {methods} in "
                         f"out={str(out)!r}: nothing to replay")
    rows = []
    for r in raw:
        err, own = np.array(r["heldout_sse"]), np.array(r["loop_heldout_sse"])
        cover = {k: np.array(r[f"heldout_{k}"]) for k in _COVERAGE}
        rows.append({"method": r["method"], "seed": r["seed"], "order": r["order"], "pushes": r["pushes"],
                     "n_regions": r["n_regions"],
                     **{f"heldout_{p}": float(err[mask].mean()) for p, mask in parts.items()},
                     **{f"loop_heldout_{p}": float(own[mask].mean()) for p, mask in parts.items()},
                     **{f"leaves_{p}": int(len(set(cover["region"][mask].tolist()))) for p, mask in parts.items()},
                     **{f"{k}_{p}": float(cover[k][mask].mean()) for k in _COVERAGE[1:] for p, mask in parts.items()}})

    def values(method: str, order: str, key: str) -> list[float]:
        by_seed = {r["seed"]: r[key] for r in rows if r["method"] == method and r["order"] == order}
        return [by_seed[s] for s in cfg.seed_list]

    means: dict[str, dict[str, float]] = {}
    coverage: dict[str, dict[str, dict[str, float]]] = {}
    comparisons: dict[str, dict[str, Any]] = {}
    pair = len(cfg.seed_list) >= 2
    for p in parts:
        key = f"heldout_{p}"
        means[p] = {f"{m}/{o}": float(np.mean(values(m, o, key))) for m in methods for o in orders}
        coverage[p] = {f"{m}/{o}": {k: float(np.mean(values(m, o, f"{k}_{p}"))) for k in ("leaves", *_COVERAGE[1:])}
                       for m in methods for o in orders}
        for m in methods:
            means[p][f"{m}/loop"] = float(np.mean(values(m, orders[0], f"loop_{key}")))
        if not pair:
            continue
        c: dict[str, Any] = {}
        for m in methods:
            if "recorded" in orders:
                c[f"{m}: recorded replay vs the loop"] = paired(values(m, "recorded", key), values(m, "recorded", f"loop_{key}"),
                                                                resamples=resamples)
                if "shuffled" in orders:
                    c[f"{m}: recorded vs shuffled"] = paired(values(m, "recorded", key), values(m, "shuffled", key),
                                                             resamples=resamples)
        for o in orders:
            for rival in methods[1:]:
                c[f"{o}: {methods[0]} vs {rival}"] = paired(values(methods[0], o, key), values(rival, o, key),
                                                            resamples=resamples)
        comparisons[p] = c
    return {"run": str(out), "scenario": scenario.name, "seeds": cfg.seed_list, "methods": methods, "orders": list(orders),
            "learner": learner, "lr": cfg.lr if lr is None else float(lr),
            "sectors": None if sectors is None else list(sectors),
            "kappa": None if learner == "random" else (cfg.kappa if kappa is None else kappa), "rows": rows, "means": means,
            "coverage": coverage, "comparisons": comparisons,
            "note": None if pair else "one seed: no paired comparisons"}
