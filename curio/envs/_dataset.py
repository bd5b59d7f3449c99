"""Datasets of pushes: collected on the batch path, saved as memory-mapped TensorDicts.

A dataset is a folder holding a TensorDict of batch size [N, T] (``data/``,
memory-mapped, one push per row, exactly what :func:`make_push_env` rolls
out) and ``metadata.json``: the scene, the command encoding, the allowed start
positions, each push's command and outcome, the seed and the curio version.
The metadata also lists every entry of ``data/`` with its dtype, shape and
the SHA-256 of its file. A save writes into a temporary folder beside ``out``
and swaps it into place at the end (:func:`curio._io.replace_dir`), so an
interrupted collection never leaves a dataset behind and a replaced one is
never lost. A load checks every metadata field, the files' sizes before it
reads them and, by default, their checksums; it opens files read-only and
never reads anything but the listed raw arrays (no pickle).
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
import re
import shutil
import stat
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tqdm.auto import tqdm

import curio
from curio._checks import is_finite_number, is_int
from curio._engine import Engine, make_engine
from curio.envs._batch import _cached_simulator, rollout_pushes
from curio.envs._scenario import Scenario, check_scenario
from curio._io import atomic_write_json, clean_leftovers, parse_json, read_json_marker, replace_dir, temp_path
from curio.envs._commands import THETA_RANGE_DEG, check_start_positions
from curio.envs._outcome import OUTCOMES, classify_outcomes
from curio.envs._scene import SceneSpec
from curio.envs._torchrl import EPISODE_STEPS, OBSERVATION_KEYS, actions_for, make_push_env

__all__ = ["DATASET_FORMAT", "DATASET_VERSION", "sample_commands", "collect_pushes", "collect_dataset",
           "save_dataset", "load_dataset", "load_dataset_metadata"]

DATASET_FORMAT = "curio.push_dataset"
DATASET_VERSION = 2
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
    if not is_int(n) or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    if not is_int(seed):
        raise TypeError(f"seed must be an int, got {seed!r}")
    if not isinstance(whole_degrees, bool):
        raise TypeError(f"whole_degrees must be a bool, got {whole_degrees!r}")
    allowed = check_start_positions(start_positions)
    gen = torch.Generator().manual_seed(seed)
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


def _run_pushes(job: tuple) -> TensorDict:
    """One job of an engine: a chunk of pushes on the batch path, in one rollout thread."""
    actions, allowed, scene, chunk_size, perturbations = job
    return rollout_pushes(actions, start_positions=allowed, scene=scene, nthread=1, chunk_size=chunk_size,
                          perturbations=perturbations)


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
    scenario: Scenario | str | None = None,
    scenario_seed: int | None = None,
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
        scenario: the scenario (default: the paper's); another one perturbs
            the pushes as ``make_push_env(seed=scenario_seed, scenario=scenario)``
            does when it makes them one after another, draw for draw.
        scenario_seed: the seed of those draws (required with a scenario other than the paper's).
    """
    if num_workers is not None and (not is_int(num_workers) or num_workers < 1):
        raise ValueError(f"num_workers must be None (all cores) or an int >= 1, got {num_workers!r}")
    if not is_int(chunk_size) or chunk_size < 1:
        raise ValueError(f"chunk_size must be an int >= 1, got {chunk_size!r}")
    for name, seq in (("positions", positions), ("thetas_deg", thetas_deg)):
        if isinstance(seq, (str, bytes)) or not hasattr(seq, "__len__"):
            raise TypeError(f"{name} must be a sequence of numbers, got {type(seq).__name__}")
    if len(positions) != len(thetas_deg) or len(positions) == 0:
        raise ValueError(f"positions and thetas_deg must be non-empty and of equal length, got {len(positions)} and {len(thetas_deg)}")
    allowed = check_start_positions(start_positions)
    actions = actions_for(positions, thetas_deg, allowed)
    scene = scene or SceneSpec()
    if num_workers is not None and (not is_int(num_workers) or num_workers < 1):
        raise ValueError(f"num_workers must be a positive integer or None (all cores), got {num_workers!r}")
    if not is_int(chunk_size) or chunk_size < 1:
        raise ValueError(f"chunk_size must be a positive integer, got {chunk_size!r}")
    if ray_address is not None and engine != "ray":
        raise ValueError(f"ray_address is only for engine='ray', got engine={engine!r}")
    workers = num_workers or os.cpu_count() or 1
    scenario = check_scenario(scenario)
    perturbations = None
    if not scenario.is_paper:
        if not is_int(scenario_seed) or not 0 <= scenario_seed < 2**32:
            raise ValueError(f"scenario_seed must be an int in [0, 2**32) with scenario {scenario.name!r}, got {scenario_seed!r}")
        # Drawn here, in push order, so that the pushes do not depend on how they are split into jobs.
        perturbations = _cached_simulator(scene, allowed, 1, chunk_size).perturbations(actions, scenario, scenario_seed)
    if engine is None:
        return rollout_pushes(actions, start_positions=allowed, scene=scene, nthread=workers, chunk_size=chunk_size,
                              progress=progress, perturbations=perturbations)
    own = not isinstance(engine, Engine)
    runner = make_engine(engine, address=ray_address, workers=num_workers if engine == "local" else None)
    chunks = list(torch.split(actions, chunk_size))
    results: list[TensorDict | None] = [None] * len(chunks)
    bar = tqdm(total=len(actions), desc="pushes", unit="push", disable=not progress)
    try:
        starts = range(0, len(actions), chunk_size)
        jobs = [(chunk, allowed, scene, chunk_size, None if perturbations is None else perturbations[i: i + chunk_size])
                for chunk, i in zip(chunks, starts)]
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


def _metadata(data: TensorDict, positions, thetas, allowed, scene: SceneSpec, seed: int | None,
              scenario: Scenario | None = None) -> dict:
    outcomes = classify_outcomes(data)
    counts = Counter(outcomes)
    extra = {} if scenario is None or scenario.is_paper else {"scenario": scenario.to_dict()}
    return {
        **extra,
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


_KEY_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$")
_DTYPES: dict[str, torch.dtype] = {
    name: getattr(torch, name) for name in ("float16", "bfloat16", "float32", "float64", "uint8", "int8", "int16", "int32", "int64", "bool")
}
_BATCH_NAMES = [None, "time"]
_FIELDS = ("format", "format_version", "curio_version", "n", "episode_steps", "seed", "scene", "start_positions",
           "command_encoding", "observation_keys", "positions", "thetas_deg", "outcomes", "outcome_rates", "entries")


def _entry_key(key) -> str:
    return "/".join((key,) if isinstance(key, str) else key)


@functools.cache
def _push_entries() -> dict[str, tuple[str, tuple[int, ...]]]:
    """The entries of a dataset: each key a push holds, with its dtype and shape per step, read from the push env's specs.

    Observations and done flags at the step's root and under ``next/``, the
    action at the root, the reward under ``next/``: exactly what
    ``make_push_env().rollout(...)`` returns. A dataset holds these entries,
    each ``[n, T, *shape]`` of this dtype, and nothing else.

    Examples:
        >>> _push_entries()["action"], _push_entries()["next/polyflap_pose"]
        (('float32', (2,)), ('float32', (6,)))
    """
    env = make_push_env()
    try:
        out = {}
        for spec, places in ((env.full_observation_spec, ("", "next/")), (env.full_done_spec, ("", "next/")),
                             (env.full_action_spec, ("",)), (env.full_reward_spec, ("next/",))):
            for key in spec.keys(True, True):
                leaf = spec[key]
                for place in places:
                    out[place + _entry_key(key)] = (str(leaf.dtype).removeprefix("torch."), tuple(leaf.shape))
    finally:
        env.close()
    return dict(sorted(out.items()))


def _entries(data: TensorDict) -> dict[str, dict]:
    """dtype and shape of every leaf of ``data`` (the checksums are added once the files are written)."""
    out = {}
    for key in data.keys(True, True, is_leaf=lambda cls: not issubclass(cls, TensorDictBase)):
        name, value = _entry_key(key), data.get(key)
        if not isinstance(value, torch.Tensor) or type(value).__name__ == "NonTensorData":
            raise ValueError(f"data entry {name!r} is a {type(value).__name__}; a dataset holds tensors only")
        if not _KEY_RE.match(name):
            raise ValueError(f"data entry {name!r}: keys must be identifiers (letters, digits, _)")
        dtype = str(value.dtype).removeprefix("torch.")
        if dtype not in _DTYPES:
            raise ValueError(f"data entry {name!r} has dtype {value.dtype}; a dataset holds {sorted(_DTYPES)}")
        if value.is_floating_point() and not _all_finite(value.detach().cpu().contiguous()):
            raise ValueError(f"data entry {name!r} holds NaN or inf; a dataset holds finite values only")
        out[name] = {"dtype": dtype, "shape": list(value.shape)}
    return dict(sorted(out.items()))


def _all_finite(value: torch.Tensor) -> bool:
    """Whether every element is finite (numpy's isfinite: about 20x torch's on this CPU for these sizes)."""
    if value.dtype == torch.bfloat16:
        return bool(torch.isfinite(value).all())
    return bool(np.isfinite(value.numpy()).all())


def _sha256_file(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _is_curio_dataset(path: Path) -> bool:
    """Whether ``path`` is a folder whose metadata.json says curio wrote it (it may be corrupt otherwise)."""
    return (path.is_dir() and not path.is_symlink()
            and read_json_marker(path / "metadata.json", DATASET_FORMAT, max_bytes=None) is not None)


def check_replaceable(out: str | os.PathLike, overwrite: bool) -> None:
    """Refuse to write a dataset at ``out`` unless it is free, or ``overwrite`` and a dataset curio wrote.

    Raises:
        FileExistsError: ``out`` exists and ``overwrite`` is False, or it is not a curio dataset.
    """
    if not isinstance(overwrite, bool):
        raise TypeError(f"overwrite must be a bool, got {overwrite!r}")
    out = Path(out)
    if not os.path.lexists(out):
        return
    if not overwrite:
        raise FileExistsError(f"out={str(out)!r} exists; pass overwrite=True (or --overwrite) to replace it")
    if not _is_curio_dataset(out):
        raise FileExistsError(f"out={str(out)!r} exists and is not a curio dataset (no metadata.json of format "
                              f"{DATASET_FORMAT!r}); curio only replaces folders it wrote, remove it yourself")


def _write_data(data: TensorDictBase, folder: Path) -> None:
    """``data`` as memory-mapped files in ``folder``, every file's blocks taken on disk before a byte is written.

    A write through a memory map to a file whose blocks the disk cannot give ends the process (SIGBUS); with
    the blocks taken first, a full disk is an ``OSError`` (ENOSPC) before any write.

    Raises:
        OSError: a file cannot be made or sized (a full disk, a file size limit, no permission).
    """
    try:
        mapped = data.memmap_like(prefix=folder)
        for file in folder.rglob("*.memmap"):
            fd = os.open(file, os.O_RDWR)
            try:
                size = os.fstat(fd).st_size
                if size:
                    os.posix_fallocate(fd, 0, size)
            finally:
                os.close(fd)
        mapped.update_(data)
    except RuntimeError as e:  # tensordict's own error when a file cannot be made or sized
        raise OSError(f"cannot write the dataset's files in {str(folder.parent)!r}: {e}") from None


def save_dataset(data: TensorDict, metadata: dict, out: str | os.PathLike, *, overwrite: bool = False) -> Path:
    """Write a dataset folder atomically: a temporary folder beside ``out``, swapped into place.

    The metadata gets the dtype, shape and SHA-256 of every entry's file and is
    checked as :func:`load_dataset` checks it, so that what is written can be
    read back. With ``overwrite`` an existing curio dataset at ``out`` is
    replaced (never another folder), and at any moment ``out`` holds the old
    dataset or the new one. Temporary folders of killed saves are removed first.

    Raises:
        FileExistsError: ``out`` exists (without ``overwrite``) or is not a curio dataset.
        ValueError: ``data`` or ``metadata`` is malformed (the field is named).
        OSError: the files cannot be written (a full disk, no permission); what was at ``out`` stays.
    """
    if not isinstance(data, TensorDictBase):
        raise TypeError(f"data must be a TensorDict [N, T], got {type(data).__name__}")
    if not isinstance(metadata, dict):
        raise TypeError(f"metadata must be a dict, got {type(metadata).__name__}")
    if not isinstance(out, (str, os.PathLike)):
        raise TypeError(f"out must be a str or os.PathLike, got {type(out).__name__}")
    out = Path(out)
    check_replaceable(out, overwrite)
    entries = _entries(data)
    meta = {**{k: v for k, v in metadata.items() if k != "entries"},
            "entries": {k: {**v, "sha256": "0" * 64} for k, v in entries.items()}}
    _check_metadata(meta, str(out))
    out.parent.mkdir(parents=True, exist_ok=True)
    clean_leftovers(out)
    tmp = temp_path(out)
    tmp.mkdir()
    try:
        _write_data(data, tmp / "data")
        for name in entries:
            meta["entries"][name]["sha256"] = _sha256_file(tmp / "data" / f"{name}.memmap")
        _check_files(tmp, meta, str(out))
        atomic_write_json(tmp / "metadata.json", meta)
        replace_dir(tmp, out)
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
    scenario: Scenario | str | None = None,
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
        scenario: the scenario (default: the paper's). Another one perturbs
            the pushes with draws seeded by ``seed`` (as ``make_push_env(seed=seed,
            scenario=scenario)`` would, see :func:`collect_pushes`) and is
            recorded in the metadata (field ``scenario``, absent for the paper's).

    Returns:
        The pushes, a TensorDict [n, 91].

    Examples:
        >>> data = collect_dataset(2, seed=0, num_workers=1, progress=False)
        >>> data.batch_size
        torch.Size([2, 91])
    """
    allowed = check_start_positions(start_positions)
    if scene is not None and not isinstance(scene, SceneSpec):
        raise TypeError(f"scene must be a SceneSpec or None, got {type(scene).__name__}")
    scene = scene or SceneSpec()
    if not is_int(seed):
        raise TypeError(f"seed must be an int, got {seed!r}")
    if out is not None:
        if not isinstance(out, (str, os.PathLike)):
            raise TypeError(f"out must be a str, os.PathLike or None, got {type(out).__name__}")
        check_replaceable(out, overwrite)
    scenario = check_scenario(scenario)
    positions, thetas = sample_commands(n, seed=seed, start_positions=allowed)
    data = collect_pushes(positions, thetas, start_positions=allowed, scene=scene, num_workers=num_workers, progress=progress,
                          engine=engine, ray_address=ray_address, chunk_size=chunk_size, scenario=scenario,
                          scenario_seed=None if scenario.is_paper else seed % 2**32)
    if out is not None:
        save_dataset(data, _metadata(data, positions, thetas, allowed, scene, seed, scenario), out, overwrite=overwrite)
    return data


def _fail(where: str, field: str, what: str, value) -> ValueError:
    return ValueError(f"dataset at {where!r} has a bad metadata field {field}: {what}, got {str(value)[:120]}")


def _check_metadata(meta: dict, where: str) -> dict:
    """Check every field of a dataset's metadata for type and range; the error names the field."""
    if meta.get("format") != DATASET_FORMAT:
        raise ValueError(f"dataset at {where!r} is not a {DATASET_FORMAT} (format={meta.get('format')!r})")
    if meta.get("format_version") != DATASET_VERSION:
        v = meta.get("format_version")
        hint = " (written by an older curio, without checksums: collect it again)" if v == 1 else ""
        raise ValueError(f"dataset at {where!r} has format_version {v!r}; this curio reads {DATASET_VERSION}{hint}")
    missing = [k for k in _FIELDS if k not in meta]
    if missing:
        raise ValueError(f"dataset at {where!r} is corrupt: metadata lacks the fields {missing}")
    unknown = sorted(set(meta) - set(_FIELDS) - {"scenario"})
    if unknown:
        raise ValueError(f"dataset at {where!r} is corrupt: metadata has unknown fields {unknown}")
    if not isinstance(meta["curio_version"], str):
        raise _fail(where, "curio_version", "a string", meta["curio_version"])
    n = meta["n"]
    if not is_int(n) or n < 1:
        raise _fail(where, "n", "an int >= 1", n)
    if meta["episode_steps"] != EPISODE_STEPS or not is_int(meta["episode_steps"]):
        raise _fail(where, "episode_steps", f"the int {EPISODE_STEPS}", meta["episode_steps"])
    if meta["seed"] is not None and not is_int(meta["seed"]):
        raise _fail(where, "seed", "an int or null", meta["seed"])
    try:
        SceneSpec.from_dict(meta["scene"])
    except (TypeError, ValueError, KeyError) as e:
        raise _fail(where, "scene", str(e), "") from None
    if "scenario" in meta:
        try:
            sc = meta["scenario"]
            if not isinstance(sc, dict):
                raise TypeError("not a dict")
            Scenario(**{k: tuple(v) if isinstance(v, list) else v for k, v in sc.items()})
        except (TypeError, ValueError) as e:
            raise _fail(where, "scenario", f"a Scenario's fields ({e})", meta["scenario"]) from None
    sp = meta["start_positions"]
    try:
        allowed = check_start_positions(sp)
    except (TypeError, ValueError) as e:
        raise _fail(where, "start_positions", str(e), "") from None
    if not isinstance(sp, list) or list(allowed) != sp:
        raise _fail(where, "start_positions", "a sorted list of distinct ints in 1..18", sp)
    if meta["command_encoding"] != COMMAND_ENCODING:
        raise _fail(where, "command_encoding", f"the string {COMMAND_ENCODING!r}", meta["command_encoding"])
    obs = meta["observation_keys"]
    if not isinstance(obs, list) or not all(isinstance(k, str) for k in obs) or not set(OBSERVATION_KEYS) <= set(obs):
        raise _fail(where, "observation_keys", f"a list of strings holding {list(OBSERVATION_KEYS)}", obs)
    pos, th, oc = meta["positions"], meta["thetas_deg"], meta["outcomes"]
    if not isinstance(pos, list) or len(pos) != n or not all(is_int(p) and p in allowed for p in pos):
        raise _fail(where, "positions", f"a list of n={n} ints among start_positions {list(allowed)}", pos)
    lo, hi = THETA_RANGE_DEG
    if not isinstance(th, list) or len(th) != n or not all(is_finite_number(t) and lo <= t <= hi for t in th):
        raise _fail(where, "thetas_deg", f"a list of n={n} finite numbers in [{lo:g}, {hi:g}]", th)
    if not isinstance(oc, list) or len(oc) != n or not all(isinstance(o, str) and o in OUTCOMES for o in oc):
        raise _fail(where, "outcomes", f"a list of n={n} strings among {list(OUTCOMES)}", oc)
    rates = meta["outcome_rates"]
    counts = Counter(oc)
    if not isinstance(rates, dict) or set(rates) != set(OUTCOMES) or not all(
        is_finite_number(rates[k]) and abs(rates[k] - counts.get(k, 0) / n) < 1e-9 for k in OUTCOMES
    ):
        raise _fail(where, "outcome_rates", "the share of each outcome among outcomes", rates)
    entries = meta["entries"]
    if not isinstance(entries, dict) or not entries:
        raise _fail(where, "entries", "a non-empty dict of key -> {dtype, shape, sha256}", entries)
    expected = _push_entries()
    for key, spec in entries.items():
        field = f"entries[{key!r}]"
        if not isinstance(key, str) or not _KEY_RE.match(key):
            raise _fail(where, field, "a key of identifiers joined by '/'", key)
        if not isinstance(spec, dict) or set(spec) != {"dtype", "shape", "sha256"}:
            raise _fail(where, field, "a dict with exactly dtype, shape and sha256", spec)
        if not isinstance(spec["dtype"], str) or spec["dtype"] not in _DTYPES:
            raise _fail(where, f"{field}.dtype", f"one of {sorted(_DTYPES)}", spec["dtype"])
        shape = spec["shape"]
        if not (isinstance(shape, list) and len(shape) >= 2 and all(is_int(d) and d >= 0 for d in shape)
                and shape[:2] == [n, EPISODE_STEPS]):
            raise _fail(where, f"{field}.shape", f"a list of ints starting [n={n}, {EPISODE_STEPS}]", shape)
        if not (isinstance(spec["sha256"], str) and re.fullmatch(r"[0-9a-f]{64}", spec["sha256"])):
            raise _fail(where, f"{field}.sha256", "64 hex digits", spec["sha256"])
        if key not in expected:
            raise _fail(where, field, f"one of a push's entries {sorted(expected)}", key)
        dtype, tail = expected[key]
        if spec["dtype"] != dtype:
            raise _fail(where, f"{field}.dtype", f"{dtype!r}, the dtype of a push's {key}", spec["dtype"])
        if shape != [n, EPISODE_STEPS, *tail]:
            raise _fail(where, f"{field}.shape", f"[n={n}, {EPISODE_STEPS}, *{list(tail)}], the shape of {n} pushes' {key}", shape)
    lost = sorted(set(expected) - set(entries))
    if lost:
        raise _fail(where, "entries", f"every entry of a push; {lost} are missing", sorted(entries))
    for k in obs:
        for name in (k, f"next/{k}"):
            spec = entries.get(name)
            if spec is None:
                raise _fail(where, "entries", f"an entry {name!r} for each observation key", sorted(entries))
            if spec["dtype"] not in ("float32", "float64") or len(spec["shape"]) != 3:
                raise _fail(where, f"entries[{name!r}]", "a float32/float64 entry [n, T, d]", spec)
        if entries[k]["shape"] != entries[f"next/{k}"]["shape"] or entries[k]["dtype"] != entries[f"next/{k}"]["dtype"]:
            raise _fail(where, f"entries['next/{k}']", f"the dtype and shape of entries[{k!r}]", entries[f"next/{k}"])
    return meta


def load_dataset_metadata(path: str | os.PathLike) -> dict:
    """Read a dataset's ``metadata.json`` and check every field (type, range, consistency).

    Raises:
        FileNotFoundError: no folder at ``path``.
        ValueError: not a curio dataset, or a field is malformed (the error names it).
    """
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path must be a str or os.PathLike, got {type(path).__name__}")
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"no dataset folder at path={str(path)!r}")
    meta_file = path / "metadata.json"
    if not meta_file.is_file():
        raise ValueError(f"path={str(path)!r} is not a curio dataset: metadata.json is missing")
    if meta_file.stat().st_size > 256 * 2**20:
        raise ValueError(f"dataset at {str(path)!r} is corrupt: metadata.json is larger than 256 MiB")
    try:
        meta = parse_json(meta_file.read_bytes(), "metadata.json")
    except ValueError as e:
        raise ValueError(f"dataset at {str(path)!r} is corrupt: {e}") from None
    if not isinstance(meta, dict):
        raise ValueError(f"dataset at {str(path)!r} is corrupt: metadata.json is not a JSON object")
    return _check_metadata(meta, str(path))


_SPARSE_MIN = 2**20  # files above this size must have at least half their bytes on disk (small ones may be inlined)


def _check_files(path: Path, meta: dict, where: str) -> dict[str, int]:
    """The data folder holds exactly the listed entries as plain files of the right sizes; returns their sizes."""
    data_dir = path / "data"
    if not data_dir.is_dir() or data_dir.is_symlink():
        raise ValueError(f"dataset at {where!r} is corrupt: its data folder is missing")
    expected = {f"{k}.memmap" for k in meta["entries"]}
    found = set()
    for root, dirs, files in os.walk(data_dir):
        for name in files + [d for d in dirs if Path(root, d).is_symlink()]:
            rel = Path(root, name).relative_to(data_dir).as_posix()
            if name == "meta.json" and not Path(root, name).is_symlink():
                continue
            if rel not in expected:
                raise ValueError(f"dataset at {where!r} holds an unexpected file data/{rel}: curio datasets hold only "
                                 "the .memmap arrays their metadata lists (a pickle or other file is never read)")
            found.add(rel)
    lost = sorted(expected - found)
    if lost:
        raise ValueError(f"dataset at {where!r} is corrupt: entries {[x.removesuffix('.memmap') for x in lost]} are missing from its data")
    sizes = {}
    for key, spec in meta["entries"].items():
        file = data_dir / f"{key}.memmap"
        st = os.lstat(file)
        if not stat.S_ISREG(st.st_mode):
            raise ValueError(f"dataset at {where!r} is corrupt: data/{key}.memmap is not a plain file")
        want = math.prod(spec["shape"]) * torch.empty((), dtype=_DTYPES[spec["dtype"]]).element_size()
        if st.st_size != want:
            raise ValueError(f"dataset at {where!r} is corrupt: data/{key}.memmap has {st.st_size} bytes, its metadata "
                             f"({spec['dtype']} {spec['shape']}) needs {want} (truncated, emptied or grown)")
        if want > _SPARSE_MIN and st.st_blocks * 512 < want // 2:
            raise ValueError(f"dataset at {where!r} is corrupt: data/{key}.memmap is a sparse file ({want} bytes, of "
                             f"which {st.st_blocks * 512} are on disk); curio writes every byte of a dataset's files")
        sizes[key] = want
    return sizes


def load_dataset(
    path: str | os.PathLike,
    *,
    expect_scene: SceneSpec | None = None,
    expect_start_positions: Sequence[int] | None = None,
    verify: bool = True,
) -> TensorDict:
    """Load a dataset folder written by :func:`collect_dataset`, checking it; nothing is written.

    Every metadata field is checked (:func:`load_dataset_metadata`), then the
    data folder: exactly the entries the metadata lists, each a plain file of
    the size its dtype and shape need (checked before a byte is read). Each
    file is opened read-only and read once; with ``verify`` its SHA-256 must be
    the one recorded at save. Every floating entry must be finite. The pushes
    are returned in memory: changing them never changes the files.

    Args:
        path: the dataset folder.
        expect_scene: if given, the dataset's scene must equal it.
        expect_start_positions: if given, the dataset's start positions must equal them.
        verify: check every file's checksum (on by default; ``False`` skips it for speed).

    Raises:
        FileNotFoundError: no folder at ``path``.
        ValueError: the dataset is corrupt (unreadable or malformed metadata,
            missing, unexpected, truncated or grown files, checksums that do
            not match, non-finite values) or does not match what is expected.
    """
    if not isinstance(verify, bool):
        raise TypeError(f"verify must be a bool, got {verify!r}")
    if expect_scene is not None and not isinstance(expect_scene, SceneSpec):
        raise TypeError(f"expect_scene must be a SceneSpec or None, got {type(expect_scene).__name__}")
    meta = load_dataset_metadata(path)
    where = str(path)
    if expect_scene is not None and SceneSpec.from_dict(meta["scene"]) != expect_scene:
        raise ValueError(f"dataset at {where!r} was collected in another scene than expect_scene")
    if expect_start_positions is not None and tuple(meta["start_positions"]) != check_start_positions(expect_start_positions):
        raise ValueError(
            f"dataset at {where!r} has start positions {meta['start_positions']}, expected {list(check_start_positions(expect_start_positions))}"
        )
    sizes = _check_files(Path(path), meta, where)
    tree: dict = {}
    for key, spec in meta["entries"].items():
        buf = bytearray(sizes[key])
        with open(Path(path) / "data" / f"{key}.memmap", "rb") as f:
            if f.readinto(buf) != len(buf) or f.read(1):
                raise ValueError(f"dataset at {where!r} is corrupt: data/{key}.memmap changed size while it was read")
        if verify and hashlib.sha256(buf).hexdigest() != spec["sha256"]:
            raise ValueError(f"dataset at {where!r} is corrupt: data/{key}.memmap does not match its checksum "
                             "(pass verify=False to load it anyway)")
        dtype = _DTYPES[spec["dtype"]]
        value = torch.frombuffer(buf, dtype=dtype) if buf else torch.empty(0, dtype=dtype)
        value = value.reshape(spec["shape"])
        if value.is_floating_point() and not _all_finite(value):
            raise ValueError(f"dataset at {where!r} is corrupt: entry {key!r} holds NaN or inf")
        node = tree
        *parents, leaf = key.split("/")
        for p in parents:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ValueError(f"dataset at {where!r} is corrupt: entry {key!r} lies under another entry")
        if leaf in node:
            raise ValueError(f"dataset at {where!r} is corrupt: entry {key!r} is also a folder")
        node[leaf] = value
    return TensorDict(tree, batch_size=[meta["n"], meta["episode_steps"]], names=_BATCH_NAMES)
