#!/usr/bin/env python
"""Benchmark the world model's training speed: seconds per epoch over N sequences of length T.

Rows, all measured in one run, with the thread settings a user gets unless
``--threads`` / ``--kernel-threads`` say otherwise: nn.LSTM + Linear and the
peephole world model on each backend (native, torch) at batch 1 and at the
default batch, each a plain SGD step on the teacher-forced loss, plus the
native backend called eagerly through its registered torch operators
(``torch.ops.curio.*``, the path torch.compile takes) instead of its autograd
Functions (the default eager path), the same numbers, to show what the
dispatcher costs; and
``--folds`` models trained as one stacked model against the same number of
single-model runs trained one after another, on each backend, twice: with the
step cross-validation takes (:func:`curio.world_models.train_on_features`
with the ``default`` preset: Adam, the fused errors, the open-loop loss) and
with the plain SGD step. Both rows of a pair run ``--epochs`` epochs each,
alternating epoch by epoch; each reports its fastest epoch, the one least
disturbed by other load. The torch backend's rows run ``--torch-measure``
sequences per epoch (it is several times slower on the CPU), the others
``--measure`` (default: all); every row scales to a whole epoch. The compiled
rows (``--compile``: the torch backend's loop compiled, and the native
backend's loss under ``torch.compile(fullgraph=True)``) come last (after
torch.compile the whole process runs slower). The training steps run as ``fit`` runs them (a small CPU model's
step on one torch intra-op thread, docs/world_model.md); ``--caller-threads``
keeps torch's thread count in them, the behaviour before, for A/B runs.
Prints a table with ratios and writes JSON.

Example:
    python scripts/bench_world_model.py --out runs/bench_world_model.json
    python scripts/bench_world_model.py --threads 1 --kernel-threads 1
"""

from __future__ import annotations

import os

if "MUJOCO_GL" not in os.environ and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ["MUJOCO_GL"] = "egl"  # headless: dm_control would otherwise try GLFW (set before curio.envs loads it)

import dataclasses
import sys
import time
from typing import Any, Sequence

import torch

from curio._cli import check_fields, parse_config
from curio._io import atomic_write_json


@dataclasses.dataclass
class BenchConfig:
    """Settings of the benchmark (every field is a command-line option).

    Attributes:
        sequences: sequences per epoch.
        steps: steps per sequence (T-1 of the default 91).
        measure: sequences actually run per row and epoch (0: all; scaled to an epoch).
        torch_measure: sequences run per epoch by the torch backend's rows (0: as --measure).
        epochs: epochs run by the batched and the sequential folds rows (each row reports its fastest).
        folds: folds of the batched-vs-sequential rows.
        threads: torch CPU threads (0: torch's default, what a user gets).
        kernel_threads: threads of the native kernel over the models of a stack (0: the library's default).
        backends: comma-separated backends to measure (those not available are left out).
        compile: add the torch.compile rows (a cold compile takes minutes).
        caller_threads: train steps on the caller's torch threads instead of the library's one-thread step (the behaviour before it, for A/B runs).
        out: JSON output.
    """

    sequences: int = 500
    steps: int = 90
    measure: int = 0
    torch_measure: int = 64
    epochs: int = 5
    folds: int = 10
    threads: int = 0
    kernel_threads: int = 0
    backends: str = "native,torch"
    compile: bool = False
    caller_threads: bool = False
    out: str = "runs/bench_world_model.json"


def _epoch_time(step, n_batches: int, measure_batches: int) -> float:
    step()  # warm-up (and compile)
    t0 = time.perf_counter()
    for _ in range(measure_batches):
        step()
    return (time.perf_counter() - t0) / measure_batches * n_batches


def run(cfg: BenchConfig) -> dict[str, Any]:
    """Runs the benchmark; returns (and writes) the results."""
    from curio.world_models import (
        LSTMWorldModel, TrainConfig, available_backends, kernel_threads, make_optimizer, make_train_config, make_world_model,
        set_kernel_threads, train_on_features,
    )
    from curio.world_models._ops import eager_ops

    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    if cfg.kernel_threads:
        set_kernel_threads(cfg.kernel_threads)
    if cfg.caller_threads:
        from curio.world_models import _threads

        _threads.SMALL_MODEL_ELEMENTS = 0  # no model counts as small: every step keeps torch's thread count
    avail = available_backends()
    backends = [b for b in cfg.backends.split(",") if avail.get(b) == "available"]
    B = TrainConfig().batch_size
    I, H, O, T, N, F = 19, 10, 6, cfg.steps, cfg.sequences, cfg.folds
    g = torch.Generator().manual_seed(0)
    x = torch.randn(F, N, T, I, generator=g)
    y = torch.randn(F, N, T, O, generator=g)
    results: dict[str, Any] = {
        "config": dataclasses.asdict(cfg), "batch_default": B, "backends": avail, "measured_backends": backends,
        "torch_threads": torch.get_num_threads(), "kernel_threads": kernel_threads(), "caller_threads": cfg.caller_threads,
        "seconds_per_epoch": {},
    }
    sec = results["seconds_per_epoch"]
    ratios: dict[str, float] = {}

    def measure_for(backend: str | None) -> int:
        if backend == "torch" and cfg.torch_measure:
            return min(N, cfg.torch_measure)
        return cfg.measure or N

    def lstm_step(b: int):
        lstm, lin = torch.nn.LSTM(I, H, batch_first=True), torch.nn.Linear(H, O)
        opt = torch.optim.SGD([*lstm.parameters(), *lin.parameters()], lr=1e-4, momentum=0.9)
        state = {"i": 0}

        def step():
            i = state["i"] % (N - b + 1)
            state["i"] += b
            opt.zero_grad()
            (0.5 * (lin(lstm(x[0, i : i + b])[0]) - y[0, i : i + b]).pow(2).sum()).backward()
            opt.step()

        return step

    def model_step(b: int, *, backend: str = "auto", compile: bool = False, num_models: int | None = None, member: int = 0,
                   ops: bool = False):
        # ops: eager calls through the registered torch operators (torch.ops.curio.*) instead of the
        # autograd Functions (the same numbers; what the dispatcher costs)
        model = LSTMWorldModel(H, num_models=num_models, compile=compile, backend=backend)
        opt = make_optimizer(model, TrainConfig(optimizer="sgd", lr=1e-4))
        xs = x[member] if num_models is None else x[:num_models]
        ys = y[member] if num_models is None else y[:num_models]
        state = {"i": 0}

        def step():
            i = state["i"] % (N - b + 1)
            state["i"] += b
            opt.zero_grad()
            with eager_ops(ops):
                pred, _ = model.forward_features(xs[..., i : i + b, :, :])
                (0.5 * (pred - ys[..., i : i + b, :, :]).pow(2).sum()).backward()
            opt.step()

        return step

    def compiled_native_step(b: int):
        # the teacher-forced loss through torch.compile(fullgraph=True) on the native backend: the
        # registered operators inside an inductor graph
        model = LSTMWorldModel(H, backend="native")
        opt = make_optimizer(model, TrainConfig(optimizer="sgd", lr=1e-4))
        state = {"i": 0}

        def loss(xb, yb):
            pred, _ = model.forward_features(xb)
            return 0.5 * (pred - yb).pow(2).sum()

        compiled = torch.compile(loss, fullgraph=True)

        def step():
            i = state["i"] % (N - b + 1)
            state["i"] += b
            opt.zero_grad()
            compiled(x[0, i : i + b], y[0, i : i + b]).backward()
            opt.step()

        return step

    def train_step(*, backend: str = "auto", num_models: int | None = None, member: int = 0):
        # the default preset's step as fit takes it: Adam, the fused errors, the open-loop loss
        config = make_train_config("default", backend=backend)
        model = make_world_model(config, num_models=num_models)
        opt = make_optimizer(model, config)
        xs = x[member] if num_models is None else x[:num_models]
        ys = y[member] if num_models is None else y[:num_models]
        k = I - O
        state = {"i": 0}

        def step():
            i = state["i"] % (N - B + 1)
            state["i"] += B
            xb, yb = xs[..., i : i + B, :, :], ys[..., i : i + B, :, :]
            ol = (xb[..., :k], xb[..., 0, k:], config.open_loop_weight) if config.open_loop_weight > 0 else None
            train_on_features(model, opt, xb, yb, grad_clip=config.grad_clip, open_loop=ol)

        return step

    # the single-model rows of one batch size alternate epoch by epoch (cfg.epochs rounds), each
    # reporting its fastest epoch, so that load that comes and goes falls on all rows alike
    for b in (1, B):
        n_batches = -(-N // b)
        rows = {f"nn.LSTM b={b}": (lstm_step(b), None)}
        for be in backends:
            rows[f"peephole {be} b={b}"] = (model_step(b, backend=be), be)
        if "native" in backends:
            rows[f"peephole native ops b={b}"] = (model_step(b, backend="native", ops=True), "native")
        times: dict[str, list[float]] = {k: [] for k in rows}
        for step, _ in rows.values():
            step()  # warm-up
        for _ in range(cfg.epochs):
            for name, (step, be) in rows.items():
                meas = max(1, min(n_batches, -(-measure_for(be) // b)))
                t0 = time.perf_counter()
                for _ in range(meas):
                    step()
                times[name].append((time.perf_counter() - t0) / meas * n_batches)
        for name, ts in times.items():
            sec[name] = min(ts)
        for be in backends:
            ratios[f"peephole {be} / nn.LSTM, b={b}"] = sec[f"peephole {be} b={b}"] / sec[f"nn.LSTM b={b}"]
        if {"native", "torch"} <= set(backends):
            ratios[f"peephole torch / native, b={b}"] = sec[f"peephole torch b={b}"] / sec[f"peephole native b={b}"]
        if "native" in backends:
            ratios[f"peephole native ops / nn.LSTM, b={b}"] = sec[f"peephole native ops b={b}"] / sec[f"nn.LSTM b={b}"]
            ratios[f"peephole native ops / native, b={b}"] = sec[f"peephole native ops b={b}"] / sec[f"peephole native b={b}"]
        print({k: round(v, 3) for k, v in sec.items()}, flush=True)
    # F folds: one stacked model against F single models run one after the other, cfg.epochs
    # epochs each; the two rows alternate epoch by epoch, so that a load that comes and goes
    # on the machine falls on both alike
    n_batches = -(-N // B)
    results["folds_epochs"] = {}
    for be in backends:
        meas = max(1, min(n_batches, -(-measure_for(be) // B)))
        for label, make in (("train step", train_step), ("plain SGD", lambda **kw: model_step(B, **kw))):
            stacked = make(backend=be, num_models=F)
            singles = [make(backend=be, member=k) for k in range(F)]
            stacked()  # warm-up
            singles[0]()
            epochs: dict[str, list[float]] = {"batched": [], "sequential": []}
            for _ in range(cfg.epochs):
                t0 = time.perf_counter()
                for _ in range(meas):
                    stacked()
                epochs["batched"].append((time.perf_counter() - t0) / meas * n_batches)
                t0 = time.perf_counter()
                for step in singles:
                    for _ in range(meas):
                        step()
                epochs["sequential"].append((time.perf_counter() - t0) / meas * n_batches)
            # the fastest epoch of each row: the least disturbed by whatever else the machine runs
            results["folds_epochs"][f"{be}, {label}"] = epochs
            for row, times in epochs.items():
                sec[f"{F} folds {row} b={B}, {be}, {label}"] = min(times)
            ratios[f"sequential / batched, {F} folds, {be}, {label}"] = (
                sec[f"{F} folds sequential b={B}, {be}, {label}"] / sec[f"{F} folds batched b={B}, {be}, {label}"]
            )
            print({k: round(v, 3) for k, v in sec.items() if "folds" in k and be in k}, flush=True)
    if {"native", "torch"} <= set(backends):
        for label in ("train step", "plain SGD"):
            ratios[f"{F} folds batched torch / native, {label}"] = (
                sec[f"{F} folds batched b={B}, torch, {label}"] / sec[f"{F} folds batched b={B}, native, {label}"]
            )
    if cfg.compile:
        # last: once torch.compile has run, the process is slower at everything else
        for b in (1, B):
            n_batches = -(-N // b)
            meas = max(1, min(n_batches, -(-measure_for(None) // b)))
            t0 = time.perf_counter()
            step = model_step(b, compile=True)
            step()
            results[f"compile_seconds b={b}"] = time.perf_counter() - t0
            sec[f"peephole compiled b={b}"] = _epoch_time(step, n_batches, meas)
            ratios[f"peephole compiled / nn.LSTM, b={b}"] = sec[f"peephole compiled b={b}"] / sec[f"nn.LSTM b={b}"]
            if "native" in backends:
                t0 = time.perf_counter()
                step = compiled_native_step(b)
                step()
                results[f"compile_seconds native b={b}"] = time.perf_counter() - t0
                sec[f"peephole native compiled b={b}"] = _epoch_time(step, n_batches, meas)
                ratios[f"peephole native compiled / native, b={b}"] = sec[f"peephole native compiled b={b}"] / sec[f"peephole native b={b}"]
    results["ratios"] = ratios
    print(f"\nseconds per epoch ({N} sequences x {T} steps, {results['torch_threads']} torch thread(s), "
          f"{results['kernel_threads']} kernel thread(s), backends measured: {', '.join(backends)}):")
    width = max(map(len, sec))
    for k, v in sec.items():
        print(f"  {k:<{width}}  {v:8.3f}")
    print("ratios:")
    for k, v in ratios.items():
        print(f"  {k:<{width + 8}}  {v:6.2f}x")
    atomic_write_json(cfg.out, results)
    return results


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Parses ``argv`` and runs."""
    cfg = parse_config(BenchConfig, argv, description=__doc__.splitlines()[0])
    try:
        check_fields(cfg, {"sequences": "int>=1", "steps": "int>=1", "measure": "int>=0", "torch_measure": "int>=0",
                           "epochs": "int>=1", "folds": "int>=1", "threads": "int>=0", "kernel_threads": "int>=0",
                           "backends": "str", "out": "str"})
    except ValueError as e:
        sys.exit(f"bench_world_model.py: error: {e}")
    return run(cfg)


if __name__ == "__main__":
    main(sys.argv[1:])
