"""Datasets of pushes: collected on all cores, saved as memory-mapped TensorDicts.

A dataset is a folder holding a TensorDict of batch size [N, T] (``data/``,
memory-mapped, one push per row, exactly what :func:`make_push_env` rolls
out) and ``metadata.json``: the scene, the command encoding, the allowed start
positions, each push's command and outcome, the seed and the curio version.
A collection writes into a temporary folder beside ``out`` and renames it into
place at the end, so an interrupted collection never leaves a dataset behind.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

import curio
from curio._parallel import imap_unordered
from curio.envs._commands import THETA_RANGE_DEG, check_start_positions
from curio.envs._outcome import OUTCOMES, classify_outcomes
from curio.envs._scene import SceneSpec
from curio.envs._torchrl import EPISODE_STEPS, OBSERVATION_KEYS, HoldCommand, actions_for, make_push_env

__all__ = ["DATASET_FORMAT", "DATASET_VERSION", "sample_commands", "collect_pushes", "collect_dataset",
           "save_dataset", "load_dataset", "load_dataset_metadata"]

DATASET_FORMAT = "curio.push_dataset"
DATASET_VERSION = 1
COMMAND_ENCODING = (
    "action[0] in [-1, 1]: K equal bins over the sorted allowed start positions; "
    "action[1] = (theta_deg - 90) / 30; motor_command = [e_0 (6), theta (rad)]"
)


def sample_commands(
    n: int, *, seed: int, start_positions: Sequence[int] | None = None, whole_degrees: bool = True
) -> tuple[list[int], list[float]]:
    """Uniformly random push commands: start positions and theta (degrees).

    Theta is drawn from [60, 120) in whole degrees, as in the original code
    (``whole_degrees=False`` draws it uniformly in [60, 120]).

    Examples:
        >>> sample_commands(3, seed=0, start_positions=[16, 17])
        ([16, 17, 17], [60.0, 103.0, 99.0])
    """
    if not isinstance(n, int) or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    allowed = check_start_positions(start_positions)
    gen = torch.Generator().manual_seed(int(seed))
    idx = torch.randint(len(allowed), (n,), generator=gen)
    lo, hi = THETA_RANGE_DEG
    if whole_degrees:
        theta = torch.randint(int(lo), int(hi), (n,), generator=gen).double()
    else:
        theta = lo + (hi - lo) * torch.rand(n, generator=gen, dtype=torch.float64)
    return [allowed[i] for i in idx.tolist()], theta.tolist()


_WORKER_ENV = None


def _worker_init(env_kwargs: dict) -> None:
    global _WORKER_ENV
    torch.set_num_threads(1)
    _WORKER_ENV = make_push_env(**env_kwargs)


def _run_pushes(actions: torch.Tensor, env=None) -> TensorDict:
    env = env if env is not None else _WORKER_ENV
    return torch.stack([env.rollout(EPISODE_STEPS, HoldCommand(a)) for a in actions])


def collect_pushes(
    positions: Sequence[int],
    thetas_deg: Sequence[float],
    *,
    start_positions: Sequence[int] | None = None,
    scene: SceneSpec | None = None,
    num_workers: int | None = None,
    chunk_size: int = 8,
    progress: bool = True,
) -> TensorDict:
    """Run the given pushes, on ``num_workers`` processes, and stack them [N, T].

    Each worker builds one TorchRL push environment and rolls pushes out
    with :class:`HoldCommand`; a push depends only on its command, so the
    result does not depend on the number of workers.

    Args:
        positions: start positions (1-18), one per push.
        thetas_deg: direction angles (degrees), one per push.
        start_positions: the environments' allowed positions (default all).
        scene: the scene (default: the original's).
        num_workers: processes (default: all cores); 1 runs in this process.
        chunk_size: pushes per task sent to a worker.
        progress: show a progress bar.
    """
    if len(positions) != len(thetas_deg) or len(positions) == 0:
        raise ValueError(f"positions and thetas_deg must be non-empty and of equal length, got {len(positions)} and {len(thetas_deg)}")
    allowed = check_start_positions(start_positions)
    actions = actions_for(positions, thetas_deg, allowed)
    env_kwargs = {"start_positions": allowed, "scene": scene}
    workers = num_workers or os.cpu_count() or 1
    if workers < 1:
        raise ValueError(f"num_workers must be >= 1, got {num_workers!r}")
    chunks = list(torch.split(actions, chunk_size))
    bar = tqdm(total=len(actions), desc="pushes", unit="push", disable=not progress)
    results: list[TensorDict | None] = [None] * len(chunks)
    try:
        n_proc = 1 if len(chunks) == 1 else min(workers, len(chunks))
        for i, result in imap_unordered(_run_pushes, chunks, n_proc, initializer=_worker_init, initargs=(env_kwargs,)):
            results[i] = result
            bar.update(len(chunks[i]))
    finally:
        bar.close()
    return torch.cat(results, 0)


def _metadata(data: TensorDict, positions, thetas, allowed, scene: SceneSpec, seed: int | None) -> dict:
    outcomes = classify_outcomes(data)
    counts = Counter(outcomes)
    return {
        "format": DATASET_FORMAT,
        "format_version": DATASET_VERSION,
        "curio_version": curio.__version__,
        "n": int(data.batch_size[0]),
        "episode_steps": int(data.batch_size[1]),
        "seed": seed,
        "scene": scene.to_dict(),
        "start_positions": list(allowed),
        "command_encoding": COMMAND_ENCODING,
        "observation_keys": list(OBSERVATION_KEYS),
        "positions": [int(p) for p in positions],
        "thetas_deg": [float(t) for t in thetas],
        "outcomes": outcomes,
        "outcome_rates": {k: counts.get(k, 0) / len(outcomes) for k in OUTCOMES},
    }


def _leaf_keys(data: TensorDict) -> list[str]:
    return sorted("/".join((k,) if isinstance(k, str) else k) for k in data.keys(True, True))


def save_dataset(data: TensorDict, metadata: dict, out: str | os.PathLike, *, overwrite: bool = False) -> Path:
    """Write a dataset folder atomically (a temporary folder renamed into place)."""
    out = Path(out)
    if out.exists() and not overwrite:
        raise FileExistsError(f"out={str(out)!r} exists; pass overwrite=True (or --overwrite) to replace it")
    out.parent.mkdir(parents=True, exist_ok=True)
    metadata = {**metadata, "keys": _leaf_keys(data)}
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        data.memmap(prefix=tmp / "data")
        with open(tmp / "metadata.json", "w") as f:
            json.dump(metadata, f, indent=1)
        if out.exists():
            trash = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
            os.replace(out, trash / "old")
            os.replace(tmp, out)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def collect_dataset(
    n: int,
    *,
    seed: int = 0,
    out: str | os.PathLike | None = None,
    start_positions: Sequence[int] | None = None,
    scene: SceneSpec | None = None,
    num_workers: int | None = None,
    progress: bool = True,
    overwrite: bool = False,
) -> TensorDict:
    """Collect ``n`` pushes with uniformly random commands (and save them to ``out``).

    Args:
        n: number of pushes.
        seed: seed of the commands (the physics itself is deterministic).
        out: folder to write the dataset to (``None``: keep it in memory).
        start_positions: allowed start positions (default all 18).
        scene: the scene (default: the original's).
        num_workers: processes (default: all cores).
        progress: show a progress bar.
        overwrite: replace an existing dataset at ``out``.

    Returns:
        The pushes, a TensorDict [n, 91].

    Examples:
        >>> data = collect_dataset(2, seed=0, num_workers=1, progress=False)
        >>> data.batch_size
        torch.Size([2, 91])
    """
    allowed = check_start_positions(start_positions)
    scene = scene or SceneSpec()
    if out is not None and Path(out).exists() and not overwrite:
        raise FileExistsError(f"out={str(out)!r} exists; pass overwrite=True (or --overwrite) to replace it")
    positions, thetas = sample_commands(n, seed=seed, start_positions=allowed)
    data = collect_pushes(positions, thetas, start_positions=allowed, scene=scene, num_workers=num_workers, progress=progress)
    if out is not None:
        save_dataset(data, _metadata(data, positions, thetas, allowed, scene, seed), out, overwrite=overwrite)
    return data


def load_dataset_metadata(path: str | os.PathLike) -> dict:
    """Read and check a dataset's ``metadata.json``."""
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"no dataset folder at path={str(path)!r}")
    meta_file = path / "metadata.json"
    if not meta_file.is_file():
        raise ValueError(f"path={str(path)!r} is not a curio dataset: metadata.json is missing")
    try:
        meta = json.loads(meta_file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"dataset at {str(path)!r} is corrupt: metadata.json does not parse ({e})") from None
    if not isinstance(meta, dict) or meta.get("format") != DATASET_FORMAT:
        raise ValueError(f"dataset at {str(path)!r} is not a {DATASET_FORMAT} (format={meta.get('format') if isinstance(meta, dict) else None!r})")
    if meta.get("format_version") != DATASET_VERSION:
        raise ValueError(f"dataset at {str(path)!r} has format_version {meta.get('format_version')!r}; this curio reads {DATASET_VERSION}")
    missing = [k for k in ("n", "episode_steps", "scene", "start_positions", "positions", "thetas_deg", "keys") if k not in meta]
    if missing:
        raise ValueError(f"dataset at {str(path)!r} is corrupt: metadata lacks {missing}")
    return meta


def load_dataset(
    path: str | os.PathLike,
    *,
    expect_scene: SceneSpec | None = None,
    expect_start_positions: Sequence[int] | None = None,
) -> TensorDict:
    """Load a dataset folder written by :func:`collect_dataset`, checking it.

    Args:
        path: the dataset folder.
        expect_scene: if given, the dataset's scene must equal it.
        expect_start_positions: if given, the dataset's start positions must equal them.

    Raises:
        FileNotFoundError: no folder at ``path``.
        ValueError: the dataset is corrupt (unreadable metadata or data,
            shapes that disagree with the metadata, non-finite values) or
            does not match what is expected.
    """
    meta = load_dataset_metadata(path)
    if expect_scene is not None and SceneSpec.from_dict(meta["scene"]) != expect_scene:
        raise ValueError(f"dataset at {str(path)!r} was collected in another scene than expect_scene")
    if expect_start_positions is not None and tuple(meta["start_positions"]) != check_start_positions(expect_start_positions):
        raise ValueError(
            f"dataset at {str(path)!r} has start positions {meta['start_positions']}, expected {list(check_start_positions(expect_start_positions))}"
        )
    try:
        data = TensorDict.load_memmap(Path(path) / "data").to_tensordict()
    except Exception as e:  # noqa: BLE001 - any failure to read the arrays means corruption
        raise ValueError(f"dataset at {str(path)!r} is corrupt: its data cannot be read ({type(e).__name__}: {e})") from None
    lost = sorted(set(meta["keys"]) - set(_leaf_keys(data)))
    if lost:
        raise ValueError(f"dataset at {str(path)!r} is corrupt: entries {lost} are missing from its data")
    expected = (meta["n"], meta["episode_steps"])
    if tuple(data.batch_size) != expected or len(meta["positions"]) != meta["n"]:
        raise ValueError(f"dataset at {str(path)!r} is corrupt: data has batch size {tuple(data.batch_size)}, metadata says {expected}")
    for key in OBSERVATION_KEYS:
        value = data.get(("next", key), None)
        if value is None:
            raise ValueError(f"dataset at {str(path)!r} is corrupt: key ('next', {key!r}) is missing")
        if not torch.isfinite(value).all():
            raise ValueError(f"dataset at {str(path)!r} is corrupt: ('next', {key!r}) holds NaN or inf")
    return data
