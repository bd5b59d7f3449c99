#!/usr/bin/env python
"""Benchmark the world model's training speed: seconds per epoch over N sequences of length T.

Rows: nn.LSTM + Linear, the peephole cell (eager and torch.compile), at batch 1 and
at the default batch; and 10 folds trained as one stacked model against ten
sequential single-model runs. Epochs are timed on ``--sequences`` sequences;
``--measure`` sequences are actually run per row and the time scaled up (batch 1
eager is slow). Prints a table with ratios and writes JSON.

Example:
    python scripts/bench_world_model.py --out bench_world_model.json
    python scripts/bench_world_model.py --no-compile --measure 50
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from typing import Any, Sequence

import torch


@dataclasses.dataclass
class BenchConfig:
    """Settings of the benchmark (every field is a command-line option)."""

    sequences: int = dataclasses.field(default=500, metadata={"help": "sequences per epoch"})
    steps: int = dataclasses.field(default=90, metadata={"help": "steps per sequence (T-1 of the default 91)"})
    measure: int = dataclasses.field(default=100, metadata={"help": "sequences actually run per batch-1 row (scaled to an epoch)"})
    folds: int = dataclasses.field(default=10, metadata={"help": "folds of the batched-vs-sequential row"})
    threads: int = dataclasses.field(default=1, metadata={"help": "torch CPU threads"})
    no_compile: bool = dataclasses.field(default=False, metadata={"help": "skip the torch.compile rows (a cold compile takes minutes)"})
    out: str = dataclasses.field(default="bench_world_model.json", metadata={"help": "JSON output"})


def _epoch_time(step, n_batches: int, measure_batches: int) -> float:
    step()  # warm-up (and compile)
    t0 = time.perf_counter()
    for _ in range(measure_batches):
        step()
    return (time.perf_counter() - t0) / measure_batches * n_batches


def run(cfg: BenchConfig) -> dict[str, Any]:
    """Runs the benchmark; returns (and writes) the results."""
    from curio.world_models import LSTMWorldModel, TrainConfig, make_optimizer

    torch.set_num_threads(cfg.threads)
    B = TrainConfig().batch_size
    I, H, O, T, N = 19, 10, 6, cfg.steps, cfg.sequences
    g = torch.Generator().manual_seed(0)
    x = torch.randn(cfg.folds, max(B, 1), T, I, generator=g)
    y = torch.randn(cfg.folds, max(B, 1), T, O, generator=g)
    results: dict[str, Any] = {"config": dataclasses.asdict(cfg), "batch_default": B, "seconds_per_epoch": {}}
    sec = results["seconds_per_epoch"]

    def lstm_step(b: int):
        lstm, lin = torch.nn.LSTM(I, H, batch_first=True), torch.nn.Linear(H, O)
        opt = torch.optim.SGD([*lstm.parameters(), *lin.parameters()], lr=1e-4, momentum=0.9)

        def step():
            opt.zero_grad()
            (0.5 * (lin(lstm(x[0, :b])[0]) - y[0, :b]).pow(2).sum()).backward()
            opt.step()

        return step

    def model_step(b: int, *, compile: bool = False, num_models: int | None = None):
        model = LSTMWorldModel(H, num_models=num_models, compile=compile)
        opt = make_optimizer(model, TrainConfig(optimizer="sgd", lr=1e-4))
        xb = x[0, :b] if num_models is None else x[:num_models, :b]
        yb = y[0, :b] if num_models is None else y[:num_models, :b]

        def step():
            opt.zero_grad()
            pred, _ = model.forward_features(xb)
            (0.5 * (pred - yb).pow(2).sum()).backward()
            opt.step()

        return step

    for b in (1, B):
        n_batches = -(-N // b)
        meas = max(1, min(n_batches, cfg.measure // b if b == 1 else max(3, cfg.measure // b)))
        sec[f"nn.LSTM b={b}"] = _epoch_time(lstm_step(b), n_batches, meas)
        sec[f"peephole eager b={b}"] = _epoch_time(model_step(b), n_batches, meas)
        if not cfg.no_compile:
            t0 = time.perf_counter()
            step = model_step(b, compile=True)
            step()
            results[f"compile_seconds b={b}"] = time.perf_counter() - t0
            sec[f"peephole compiled b={b}"] = _epoch_time(step, n_batches, meas)
        print({k: round(v, 3) for k, v in sec.items()}, flush=True)
    F = cfg.folds
    n_batches = -(-N // B)
    meas = max(3, min(n_batches, cfg.measure // B))
    sec[f"{F} folds batched b={B}"] = _epoch_time(model_step(B, num_models=F), n_batches, meas)
    sec[f"{F} folds sequential b={B}"] = F * sec[f"peephole eager b={B}"]
    ratios = {
        "peephole eager / nn.LSTM, b=1": sec["peephole eager b=1"] / sec["nn.LSTM b=1"],
        f"peephole eager / nn.LSTM, b={B}": sec[f"peephole eager b={B}"] / sec[f"nn.LSTM b={B}"],
        f"sequential / batched, {F} folds": sec[f"{F} folds sequential b={B}"] / sec[f"{F} folds batched b={B}"],
    }
    if not cfg.no_compile:
        ratios["peephole compiled / nn.LSTM, b=1"] = sec["peephole compiled b=1"] / sec["nn.LSTM b=1"]
        ratios[f"peephole compiled / nn.LSTM, b={B}"] = sec[f"peephole compiled b={B}"] / sec[f"nn.LSTM b={B}"]
    results["ratios"] = ratios
    print(f"\nseconds per epoch ({N} sequences x {T} steps, {cfg.threads} thread(s)):")
    width = max(map(len, sec))
    for k, v in sec.items():
        print(f"  {k:<{width}}  {v:8.3f}")
    print("ratios:")
    for k, v in ratios.items():
        print(f"  {k:<{width + 8}}  {v:6.2f}x")
    with open(cfg.out, "w") as f:
        json.dump(results, f, indent=2)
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
