"""Datasets of pushes: collected on the batch path, saved as memory-mapped TensorDicts.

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
from curio._engine import Engine, make_engine
from curio.envs._batch import rollout_pushes
from curio.envs._commands import THETA_RANGE_DEG, check_start_positions
from curio.envs._outcome import OUTCOMES, classify_outcomes
from curio.envs._scene import SceneSpec
from curio.envs._torchrl import OBSERVATION_KEYS, actions_for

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


def _worker_init() -> None:
    """A worker process of the local engine: one torch thread (the pushes run in MuJoCo's threads)."""
    torch.set_num_threads(1)


def _run_pushes(job: tuple[torch.Tensor, tuple[int, ...], SceneSpec, int]) -> TensorDict:
    """One job of an engine: a chunk of pushes on the batch path, in one rollout thread."""
    actions, allowed, scene, chunk_size = job
    return rollout_pushes(actions, start_positions=allowed, scene=scene, nthread=1, chunk_size=chunk_size)


def collect_pushes(
    positions: Sequence[int],
    thetas_deg: Sequence[float],
    *,
    start_positions: Sequence[int] | None = None,
    scene: SceneSpec | None = None,
    num_workers: int | None = None,
    chunk_size: int = 16,
    progress: bool = True,
    engine: str | Engine | None = None,
    ray_address: str | None = None,
) -> TensorDict:
    """Run the given pushes on the batch path and stack them [N, T].

    The pushes are simulated whole in MuJoCo's C threads
    (:class:`curio.envs.PushSimulator`), with trajectories equal, bit for
    bit, to ``make_push_env(...).rollout(91, HoldCommand(action))``. A push
    depends only on its command, so the result depends neither on the number
    of threads or workers nor on the engine.

    Args:
        positions: start positions (1-18), one per push.
        thetas_deg: direction angles (degrees), one per push.
        start_positions: the environments' allowed positions (default all).
        scene: the scene (default: the original's).
        num_workers: threads of the rollout in this process (default: all
            cores); with an engine, at most this many local worker processes.
        chunk_size: pushes per rollout call, and per job of an engine.
        progress: show a progress bar.
        engine: ``None`` (this process, ``num_workers`` rollout threads),
            ``"local"`` (chunks of pushes on curio's process pool), ``"ray"``
            (one Ray task per chunk, on the cluster at ``ray_address``, or a
            local Ray instance without one) or an :class:`curio.Engine`.
        ray_address: the Ray cluster of ``engine="ray"``.
    """
    if len(positions) != len(thetas_deg) or len(positions) == 0:
        raise ValueError(f"positions and thetas_deg must be non-empty and of equal length, got {len(positions)} and {len(thetas_deg)}")
    allowed = check_start_positions(start_positions)
    actions = actions_for(positions, thetas_deg, allowed)
    scene = scene or SceneSpec()
    if num_workers is not None and (isinstance(num_workers, bool) or not isinstance(num_workers, int) or num_workers < 1):
        raise ValueError(f"num_workers must be a positive integer or None (all cores), got {num_workers!r}")
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
        raise ValueError(f"chunk_size must be a positive integer, got {chunk_size!r}")
    if ray_address is not None and engine != "ray":
        raise ValueError(f"ray_address is only for engine='ray', got engine={engine!r}")
    workers = num_workers or os.cpu_count() or 1
    if engine is None:
        return rollout_pushes(actions, start_positions=allowed, scene=scene, nthread=workers, chunk_size=chunk_size,
                              progress=progress)
    own = not isinstance(engine, Engine)
    runner = make_engine(engine, address=ray_address, workers=num_workers if engine == "local" else None)
    chunks = list(torch.split(actions, chunk_size))
    results: list[TensorDict | None] = [None] * len(chunks)
    bar = tqdm(total=len(actions), desc="pushes", unit="push", disable=not progress)
    try:
        jobs = [(chunk, allowed, scene, chunk_size) for chunk in chunks]
        init = _worker_init if runner.kind == "local" else None
        for i, result in runner.map_unordered(_run_pushes, jobs, initializer=init):
            if results[i] is not None or not torch.equal(result["action"][:, 0], chunks[i]):
                raise RuntimeError(f"chunk {i} of the pushes came back twice or with other commands")
            results[i] = result
            bar.update(len(chunks[i]))
    finally:
        bar.close()
        if own:
            runner.close()
    lost = [i for i, r in enumerate(results) if r is None]
    if lost:
        raise RuntimeError(f"chunks {lost} of the pushes never came back from engine {runner.kind!r}")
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
    engine: str | Engine | None = None,
    ray_address: str | None = None,
    chunk_size: int = 16,
) -> TensorDict:
    """Collect ``n`` pushes with uniformly random commands (and save them to ``out``).

    Args:
        n: number of pushes.
        seed: seed of the commands (the physics itself is deterministic).
        out: folder to write the dataset to (``None``: keep it in memory).
        start_positions: allowed start positions (default all 18).
        scene: the scene (default: the original's).
        num_workers: rollout threads, or local worker processes with ``engine="local"`` (default: all cores).
        progress: show a progress bar.
        overwrite: replace an existing dataset at ``out``.
        engine: where the pushes run: ``None`` (this process), ``"local"``, ``"ray"`` or an
            :class:`curio.Engine` (see :func:`collect_pushes`).
        ray_address: the Ray cluster of ``engine="ray"`` (``None``: a local Ray instance).
        chunk_size: pushes per rollout call and per job of an engine.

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
    data = collect_pushes(positions, thetas, start_positions=allowed, scene=scene, num_workers=num_workers, progress=progress,
                          engine=engine, ray_address=ray_address, chunk_size=chunk_size)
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
