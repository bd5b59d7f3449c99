"""load_dataset of N pushes, side by side: the 28a63db read path, the checked load with and without checksums.

Rows (median of --repeats rounds, each round timing every row once in turn, after the
files were read once, so the page cache is warm for every row alike):

- ``before (28a63db read path)``: ``TensorDict.load_memmap(data).to_tensordict()``
  and the finiteness check of the observation keys, as ``load_dataset`` did at
  28a63db (memmaps opened writable, no checksum, no size checks);
- ``load_dataset(verify=False)``: every metadata field, sizes before reading,
  read-only reads, every floating entry checked finite;
- ``load_dataset(verify=True)`` (the default): the same plus SHA-256 of every file;
- ``checksum alone``: SHA-256 of the same files, nothing else (the cost verification adds);
- with ``--compare FILE`` (another checkout's ``curio/envs/_dataset.py``), ``load_dataset(verify=True), FILE``:
  that version's checked load, imported beside this one into the same process (it reads the shared helpers
  from this curio), so the two loads are timed side by side.

    python scripts/bench_dataset.py --n 500 --data runs/bench_dataset_500
    git worktree add /tmp/base 0d789b9 && python scripts/bench_dataset.py --compare /tmp/base/curio/envs/_dataset.py
"""

from __future__ import annotations

import os

if "MUJOCO_GL" not in os.environ and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ["MUJOCO_GL"] = "egl"  # headless: dm_control would otherwise try GLFW (set before curio.envs loads it)

import dataclasses
import hashlib
import importlib.util
import json
import statistics
import sys
import time
from pathlib import Path

import torch
from tensordict import TensorDict

from curio._cli import check_fields, parse_config
from curio.envs import OBSERVATION_KEYS, collect_dataset, load_dataset


@dataclasses.dataclass
class BenchDatasetConfig:
    """Settings of the dataset-loading benchmark.

    Attributes:
        n: pushes in the dataset.
        data: the dataset folder (collected there if missing).
        repeats: timed loads per row.
        out: JSON file for the timings (none: do not write one).
        compare: another version's curio/envs/_dataset.py, whose load_dataset is timed beside this one's.
    """

    n: int = 500
    data: str = "runs/bench_dataset_500"
    repeats: int = 7
    out: str | None = None
    compare: str | None = None

    def __post_init__(self) -> None:
        check_fields(self, {"n": "int>=1", "data": "str", "repeats": "int>=1", "out": "?str", "compare": "?str"})
        if self.compare is not None and not Path(self.compare).is_file():
            raise ValueError(f"--compare must be a file (another checkout's curio/envs/_dataset.py), got {self.compare!r}")


def _before(path: Path) -> TensorDict:
    data = TensorDict.load_memmap(path / "data").to_tensordict()
    for key in OBSERVATION_KEYS:
        if not torch.isfinite(data.get(("next", key))).all():
            raise ValueError(key)
    return data


def _checksums(path: Path) -> None:
    for f in sorted((path / "data").rglob("*.memmap")):
        with open(f, "rb") as fh:
            hashlib.file_digest(fh, "sha256")


def _other_load(module: str):
    """The ``load_dataset`` of another version of curio/envs/_dataset.py, imported under a name of its own."""
    spec = importlib.util.spec_from_file_location("_curio_dataset_compared", module)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.load_dataset


def main(argv: list[str] | None = None) -> dict:
    cfg = parse_config(BenchDatasetConfig, argv, description=__doc__.split("\n")[0])
    path = Path(cfg.data)
    if not path.exists():
        collect_dataset(cfg.n, seed=0, out=path, progress=True)
    torch.set_num_threads(1)
    rows = {
        "before (28a63db read path)": lambda: _before(path),
        "load_dataset(verify=False)": lambda: load_dataset(path, verify=False),
        "load_dataset(verify=True)": lambda: load_dataset(path),
        "checksum alone": lambda: _checksums(path),
    }
    if cfg.compare:
        other = _other_load(cfg.compare)
        rows[f"load_dataset(verify=True), {cfg.compare}"] = lambda: other(path)
        assert (other(path) == _before(path)).all(), "the loads disagree"
    reference = _before(path)
    assert (load_dataset(path) == reference).all(), "the loads disagree"
    samples: dict[str, list[float]] = {name: [] for name in rows}
    for fn in rows.values():
        fn()
    for _ in range(cfg.repeats):  # the rows in turn, so that a change in the machine's load hits every row alike
        for name, fn in rows.items():
            t0 = time.perf_counter()
            fn()
            samples[name].append(time.perf_counter() - t0)
    times = {name: statistics.median(v) for name, v in samples.items()}
    mib = sum(f.stat().st_size for f in (path / "data").rglob("*.memmap")) / 2**20
    base = times["before (28a63db read path)"]
    print(f"load of {reference.batch_size[0]} pushes ({mib:.1f} MiB in {len(list((path / 'data').rglob('*.memmap')))} files), "
          f"median of {cfg.repeats}")
    for name, t in times.items():
        print(f"{name:<30}{t * 1e3:>9.1f} ms {t / base:>7.2f}x before")
    if cfg.compare:
        other = times[f"load_dataset(verify=True), {cfg.compare}"]
        print(f"load_dataset(verify=True): {times['load_dataset(verify=True)'] / other:.3f}x {cfg.compare}'s")
    extra = times["load_dataset(verify=True)"] - times["load_dataset(verify=False)"]
    print(f"verification adds {extra * 1e3:.1f} ms; the checksum alone costs {times['checksum alone'] * 1e3:.1f} ms; "
          f"verify=False vs before: {times['load_dataset(verify=False)'] / base:.2f}x")
    result = {"n": int(reference.batch_size[0]), "mib": mib, "seconds": times}
    if cfg.out:
        Path(cfg.out).write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main(sys.argv[1:])
