#!/usr/bin/env python
"""Benchmark the world model's training speed: seconds per epoch over N sequences of length T.

Rows, all measured in one run: nn.LSTM + Linear and the peephole world model
(eager; torch.compile with ``--compile``) at batch 1 and at the default batch,
each a plain SGD step on the teacher-forced loss; and ``--folds`` models
trained as one stacked model against the same number of single-model runs
trained one after another, twice: with the step cross-validation takes
(:func:`curio.world_models.train_on_features` with the ``default``
preset: Adam, the fused errors, the open-loop loss) and with the
plain SGD step. Both rows of a pair actually run, ``--epochs`` epochs each,
alternating epoch by epoch; each reports its fastest epoch, the one least
disturbed by other load. The compiled rows come last (after torch.compile
the whole process runs slower). Every row runs
``--measure`` sequences per epoch (default: all of them) after one warm-up
batch and scales to the epoch. ``--threads`` (torch's intra-op threads) and
``--kernel-threads`` (the compiled kernel's, over the models of a stack) apply
to every row. Prints a table with ratios and writes JSON.

Example:
    python scripts/bench_world_model.py --kernel-threads 2 --out runs/bench_world_model.json
    python scripts/bench_world_model.py --compile --measure 100
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from typing import Any, Sequence

import torch

from curio._io import atomic_write_json


@dataclasses.dataclass
class BenchConfig:
    """Settings of the benchmark (every field is a command-line option)."""

    sequences: int = dataclasses.field(default=500, metadata={"help": "sequences per epoch"})
    steps: int = dataclasses.field(default=90, metadata={"help": "steps per sequence (T-1 of the default 91)"})
    measure: int = dataclasses.field(default=0, metadata={"help": "sequences actually run per row and epoch (0: all; scaled to an epoch)"})
    epochs: int = dataclasses.field(default=5, metadata={"help": "epochs run by the batched and the sequential folds rows (each row reports its fastest)"})
    folds: int = dataclasses.field(default=10, metadata={"help": "folds of the batched-vs-sequential rows"})
    threads: int = dataclasses.field(default=1, metadata={"help": "torch CPU threads"})
    kernel_threads: int = dataclasses.field(default=1, metadata={"help": "threads of the compiled kernel over the models of a stack"})
    compile: bool = dataclasses.field(default=False, metadata={"help": "add the torch.compile rows (a cold compile takes minutes)"})
    out: str = dataclasses.field(default="runs/bench_world_model.json", metadata={"help": "JSON output"})


def _epoch_time(step, n_batches: int, measure_batches: int) -> float:
    step()  # warm-up (and compile)
    t0 = time.perf_counter()
    for _ in range(measure_batches):
        step()
    return (time.perf_counter() - t0) / measure_batches * n_batches


def run(cfg: BenchConfig) -> dict[str, Any]:
    """Runs the benchmark; returns (and writes) the results."""
    from curio.world_models import LSTMWorldModel, TrainConfig, make_optimizer, make_train_config, make_world_model, set_kernel_threads, train_on_features
    from curio.world_models._kernel import kernel_available

    torch.set_num_threads(cfg.threads)
    set_kernel_threads(cfg.kernel_threads)
    B = TrainConfig().batch_size
    I, H, O, T, N, F = 19, 10, 6, cfg.steps, cfg.sequences, cfg.folds
    g = torch.Generator().manual_seed(0)
    x = torch.randn(F, N, T, I, generator=g)
    y = torch.randn(F, N, T, O, generator=g)
    results: dict[str, Any] = {"config": dataclasses.asdict(cfg), "batch_default": B, "kernel": kernel_available(), "seconds_per_epoch": {}}
    sec = results["seconds_per_epoch"]
    measure = cfg.measure or N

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

    def model_step(b: int, *, compile: bool = False, num_models: int | None = None, member: int = 0):
        model = LSTMWorldModel(H, num_models=num_models, compile=compile)
        opt = make_optimizer(model, TrainConfig(optimizer="sgd", lr=1e-4))
        xs = x[member] if num_models is None else x[:num_models]
        ys = y[member] if num_models is None else y[:num_models]
        state = {"i": 0}

        def step():
            i = state["i"] % (N - b + 1)
            state["i"] += b
            opt.zero_grad()
            pred, _ = model.forward_features(xs[..., i : i + b, :, :])
            (0.5 * (pred - ys[..., i : i + b, :, :]).pow(2).sum()).backward()
            opt.step()

        return step

    def train_step(num_models: int | None = None, member: int = 0):
        # the default preset's step as fit takes it: Adam, the fused errors, the open-loop loss
        config = make_train_config("default")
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

    for b in (1, B):
        n_batches = -(-N // b)
        meas = max(1, min(n_batches, -(-measure // b)))
        sec[f"nn.LSTM b={b}"] = _epoch_time(lstm_step(b), n_batches, meas)
        sec[f"peephole eager b={b}"] = _epoch_time(model_step(b), n_batches, meas)
        print({k: round(v, 3) for k, v in sec.items()}, flush=True)
    # F folds: one stacked model against F single models run one after the other, cfg.epochs
    # epochs each; the two rows alternate epoch by epoch, so that a load that comes and goes
    # on the machine falls on both alike
    n_batches = -(-N // B)
    meas = max(1, min(n_batches, -(-measure // B)))
    results["folds_epochs"] = {}
    ratios = {
        "peephole eager / nn.LSTM, b=1": sec["peephole eager b=1"] / sec["nn.LSTM b=1"],
        f"peephole eager / nn.LSTM, b={B}": sec[f"peephole eager b={B}"] / sec[f"nn.LSTM b={B}"],
    }
    for label, make in (("train step", train_step), ("plain SGD", lambda **kw: model_step(B, **kw))):
        stacked = make(num_models=F)
        singles = [make(member=k) for k in range(F)]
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
        results["folds_epochs"][label] = epochs
        for row, times in epochs.items():
            sec[f"{F} folds {row} b={B}, {label}"] = min(times)
        ratios[f"sequential / batched, {F} folds, {label}"] = (
            sec[f"{F} folds sequential b={B}, {label}"] / sec[f"{F} folds batched b={B}, {label}"]
        )
        print({k: round(v, 3) for k, v in sec.items() if "folds" in k}, flush=True)
    if cfg.compile:
        # last: once torch.compile has run, the process is slower at everything else (measured:
        # the plain-SGD folds ratio 3.7-3.8x after it, 4.2-4.3x without)
        for b in (1, B):
            n_batches = -(-N // b)
            meas = max(1, min(n_batches, -(-measure // b)))
            t0 = time.perf_counter()
            step = model_step(b, compile=True)
            step()
            results[f"compile_seconds b={b}"] = time.perf_counter() - t0
            sec[f"peephole compiled b={b}"] = _epoch_time(step, n_batches, meas)
        ratios["peephole compiled / nn.LSTM, b=1"] = sec["peephole compiled b=1"] / sec["nn.LSTM b=1"]
        ratios[f"peephole compiled / nn.LSTM, b={B}"] = sec[f"peephole compiled b={B}"] / sec[f"nn.LSTM b={B}"]
    results["ratios"] = ratios
    print(f"\nseconds per epoch ({N} sequences x {T} steps, {cfg.threads} torch thread(s), "
          f"{cfg.kernel_threads} kernel thread(s), kernel={results['kernel']}):")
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
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for f in dataclasses.fields(BenchConfig):
        flag = "--" + f.name.replace("_", "-")
        if f.type in ("bool", bool):
            parser.add_argument(flag, action="store_true", help=f.metadata["help"])
        else:
            parser.add_argument(flag, type=int if f.type in ("int", int) else str, default=f.default, help=f.metadata["help"])
    return run(BenchConfig(**vars(parser.parse_args(argv))))


if __name__ == "__main__":
    main(sys.argv[1:])
