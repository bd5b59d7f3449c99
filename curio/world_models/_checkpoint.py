"""Saving and loading world models with their normalisation, feature layout and config."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from curio._io import atomic_torch_save

from ._features import FeatureLayout
from ._model import LSTMWorldModel

__all__ = ["save_checkpoint", "load_checkpoint", "CHECKPOINT_FORMAT"]

CHECKPOINT_FORMAT = "curio.world_model/1"


def save_checkpoint(model: LSTMWorldModel, path: str | os.PathLike, *, extra: dict[str, Any] | None = None) -> Path:
    """Writes ``model`` (weights, normalisation buffers, config, layout) atomically to ``path``.

    Args:
        model: the model (a single one or a stack).
        path: the file to write; its folder is created.
        extra: JSON-like metadata stored alongside (e.g. the training config and scores).

    Returns:
        the path written.

    Examples:
        >>> import tempfile, os
        >>> m = LSTMWorldModel()
        >>> p = save_checkpoint(m, os.path.join(tempfile.mkdtemp(), "wm.pt"))
        >>> load_checkpoint(p).hidden_size
        10
    """
    if not isinstance(model, LSTMWorldModel):
        raise ValueError(f"save_checkpoint: model must be an LSTMWorldModel, got {type(model).__name__}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": CHECKPOINT_FORMAT,
        "config": model.config(),
        "layout": model.layout.to_dict(),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "extra": extra or {},
    }
    return atomic_torch_save(payload, path)


def load_checkpoint(
    path: str | os.PathLike,
    *,
    layout: FeatureLayout | None = None,
    return_extra: bool = False,
) -> LSTMWorldModel | tuple[LSTMWorldModel, dict[str, Any]]:
    """Rebuilds a model saved by :func:`save_checkpoint`.

    Args:
        path: the checkpoint file.
        layout: the feature layout the caller needs; a checkpoint with another fails.
        return_extra: also return the stored metadata.

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: not a curio world-model checkpoint, corrupt, or its layout does not fit.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"load_checkpoint: no checkpoint file at {str(path)!r}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 - any unpickling failure means a corrupt file
        raise ValueError(f"load_checkpoint: {str(path)!r} is not a readable checkpoint ({type(err).__name__}: {err})") from err
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        got = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise ValueError(f"load_checkpoint: {str(path)!r} is not a {CHECKPOINT_FORMAT!r} checkpoint (format {got!r})")
    try:
        stored = FeatureLayout(**payload["layout"])
        config = dict(payload["config"])
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"load_checkpoint: {str(path)!r} has a corrupt layout or config ({err})") from err
    if layout is not None and stored != layout:
        raise ValueError(
            f"load_checkpoint: {str(path)!r} was saved for feature layout {stored.to_dict()}, "
            f"but layout {layout.to_dict()} is required"
        )
    model = LSTMWorldModel.from_config(config)
    try:
        model.load_state_dict(payload["state_dict"])
    except (KeyError, RuntimeError) as err:
        raise ValueError(f"load_checkpoint: the weights in {str(path)!r} do not fit its config ({err})") from err
    model.eval()
    if return_extra:
        return model, dict(payload.get("extra", {}))
    return model
