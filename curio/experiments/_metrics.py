"""Metrics of a curiosity run as they happen, through torchrl's loggers (:mod:`torchrl.record.loggers`).

Each loop is one stream (one torchrl experiment, named ``<method>_seed<seed>``)
written under its own folder, so loops in several worker processes never share
a file; each offline model's training is one stream too (``offline_seed<seed>``).
A loop logs, at each point of its learning curve (the step is the number of
pushes so far), its held-out error (``heldout_avg_sse``, and per sector of the
held-out set ``heldout_avg_sse/<sector>``), its number of regions
(``regions``) and the share of its pushes so far in each sector of the command
space (``share/<sector>``); the offline training logs its losses per epoch.

With the CSV logger (the default) a resumed loop first drops the points its
stream holds beyond its checkpoint, so that after a kill and ``resume`` every
point is there once. Other loggers cannot take points back: after a kill, the
points between the last checkpoint and the kill are logged again, with the
same steps. The run's JSON, CSV and PNG files stay its record.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

from curio._io import atomic_write_text

__all__ = ["LOGGERS", "check_logger", "stream_logger"]

LOGGERS: tuple[str, ...] = ("csv", "tensorboard", "wandb", "mlflow", "none")
"""The loggers a run may write its metrics to (``"none"``: no metrics as they happen)."""

_PACKAGES = {"tensorboard": ("tensorboard", "tensorboard"), "wandb": ("wandb", "wandb"), "mlflow": ("mlflow", "mlflow")}


def check_logger(kind: Any) -> None:
    """Refuse a logger that is not one of :data:`LOGGERS` (ValueError) or whose package is missing (ImportError).

    Examples:
        >>> check_logger("csv")
        >>> check_logger("stdout")
        Traceback (most recent call last):
        ...
        ValueError: logger must be one of ['csv', 'tensorboard', 'wandb', 'mlflow', 'none'], got 'stdout'
    """
    if kind not in LOGGERS:
        raise ValueError(f"logger must be one of {list(LOGGERS)}, got {kind!r}")
    if kind in _PACKAGES:
        module, package = _PACKAGES[kind]
        if importlib.util.find_spec(module) is None:
            raise ImportError(f"logger {kind!r} needs the {package} package, which is not installed: "
                              f"pip install {package} (or use the default logger 'csv')")


def _drop_after(folder: Path, last: int) -> None:
    """Drop the points of a CSV stream whose step is above ``last`` (each scalar file rewritten atomically)."""
    for path in sorted((folder / "scalars").rglob("*.csv")) if (folder / "scalars").is_dir() else ():
        lines = path.read_text().splitlines()
        kept = [line for line in lines if line and int(float(line.split(",", 1)[0])) <= last]
        if len(kept) != len(lines):
            atomic_write_text(path, "".join(f"{line}\n" for line in kept))


def stream_logger(kind: str, folder: str | Path, name: str, *, resumed_at: int | None = None) -> Any | None:
    """The torchrl logger of one stream, ``folder/name`` (None with ``kind="none"``).

    Args:
        kind: one of :data:`LOGGERS`.
        folder: where the stream is written (for CSV: ``folder/name/scalars/<metric>.csv``).
        name: the stream's name (the torchrl experiment's).
        resumed_at: the step the stream's work resumes after (the pushes of a loop's checkpoint); None: it
            starts afresh. A CSV stream keeps the points up to it and drops the rest (all of them when None),
            which will be logged again.

    Examples:
        >>> import tempfile
        >>> folder = tempfile.mkdtemp()
        >>> log = stream_logger("csv", folder, "active_seed0")
        >>> log.log_scalar("regions", 1, step=0); log.log_scalar("regions", 2, step=5)
        >>> log = stream_logger("csv", folder, "active_seed0", resumed_at=3)  # resumed after step 3
        >>> (Path(folder) / "active_seed0" / "scalars" / "regions.csv").read_text()
        '0,1.0\\n'
    """
    check_logger(kind)
    if kind == "none":
        return None
    from torchrl.record.loggers import get_logger

    folder = Path(folder)
    if kind == "csv":
        _drop_after(folder / name, -1 if resumed_at is None else int(resumed_at))
    return get_logger(kind, logger_name=str(folder), experiment_name=name)
