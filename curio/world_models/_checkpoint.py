"""Saving and loading world models with their normalisation, feature layout and config."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import torch

from curio._tensorfile import load_tensors, save_tensors

from ._features import FeatureLayout
from ._model import LSTMWorldModel

__all__ = ["save_checkpoint", "load_checkpoint", "CHECKPOINT_FORMAT"]

CHECKPOINT_FORMAT = "curio.world_model/2"
_KIND = "curio.world_model"


def _json_like(value: Any) -> bool:
    if value is None or isinstance(value, (bool, int, str)):
        return True
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, (list, tuple)):
        return all(_json_like(v) for v in value)
    if isinstance(value, dict):
        return all(isinstance(k, str) and _json_like(v) for k, v in value.items())
    return False


def save_checkpoint(model: LSTMWorldModel, path: str | os.PathLike, *, extra: dict[str, Any] | None = None) -> Path:
    """Writes ``model`` (weights, normalisation buffers, config, layout) atomically to ``path``.

    The file is a curio tensor file (:mod:`curio._tensorfile`: a JSON header and
    raw tensor bytes, no pickle), so loading it can never run code.

    Args:
        model: the model (a single one or a stack).
        path: the file to write; its folder is created.
        extra: JSON metadata stored alongside (e.g. the training config and scores): str keys,
            finite numbers, strings, bools, None, lists and dicts.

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
    if extra is not None and not (isinstance(extra, dict) and _json_like(extra)):
        raise ValueError("save_checkpoint: extra must be a dict of JSON values (str keys, finite numbers, str, "
                         f"bool, None, lists, dicts), got {str(extra)[:200]}")
    path = Path(path)
    payload = {
        "format": CHECKPOINT_FORMAT,
        "config": model.config(),
        "layout": model.layout.to_dict(),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "extra": extra or {},
    }
    return save_tensors(path, payload, kind=_KIND)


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
        ValueError: not a curio world-model checkpoint (a pickle is refused unread), truncated,
            corrupt (checksum, non-finite weights, normalisation scales <= 0, weights that do not fit the config:
            checked before the model is built, so a config claiming a huge model allocates nothing),
            or its layout does not fit.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"load_checkpoint: path must be a str or os.PathLike, got {type(path).__name__}")
    if layout is not None and not isinstance(layout, FeatureLayout):
        raise TypeError(f"load_checkpoint: layout must be a FeatureLayout or None, got {type(layout).__name__}")
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"load_checkpoint: no checkpoint file at {str(path)!r}")
    try:
        payload = load_tensors(path, kind=_KIND)
    except ValueError as err:
        raise ValueError(f"load_checkpoint: {err}") from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        got = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise ValueError(f"load_checkpoint: {str(path)!r} is not a {CHECKPOINT_FORMAT!r} checkpoint (format {got!r})")
    if set(payload) != {"format", "config", "layout", "state_dict", "extra"}:
        raise ValueError(f"load_checkpoint: {str(path)!r} is corrupt: entries {sorted(map(str, payload))}")
    config, extra, state = payload["config"], payload["extra"], payload["state_dict"]
    if not (isinstance(config, dict) and _json_like(config)):
        raise ValueError(f"load_checkpoint: {str(path)!r} is corrupt: its config is not a dict of JSON values")
    if not (isinstance(extra, dict) and _json_like(extra)):
        raise ValueError(f"load_checkpoint: {str(path)!r} is corrupt: its extra is not a dict of JSON values")
    if not (isinstance(state, dict) and all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items())):
        raise ValueError(f"load_checkpoint: {str(path)!r} is corrupt: its state_dict is not a dict of named tensors")
    bad = [k for k, v in state.items() if (v.is_floating_point() or v.is_complex()) and not torch.isfinite(v).all()]
    if bad:
        raise ValueError(f"load_checkpoint: {str(path)!r} is corrupt: {bad} hold NaN or inf")
    try:
        stored = FeatureLayout(**payload["layout"])
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"load_checkpoint: {str(path)!r} has a corrupt layout ({err})") from None
    if layout is not None and stored != layout:
        raise ValueError(
            f"load_checkpoint: {str(path)!r} was saved for feature layout {stored.to_dict()}, "
            f"but layout {layout.to_dict()} is required"
        )
    try:
        with torch.device("meta"):  # the shapes the config needs, with nothing allocated (a config may claim any size)
            shell = LSTMWorldModel.from_config(dict(config))
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        raise ValueError(f"load_checkpoint: {str(path)!r} has a corrupt config ({type(err).__name__}: {err})") from None
    if shell.layout != stored:
        raise ValueError(f"load_checkpoint: {str(path)!r} is corrupt: its config's layout is not its layout")
    own = shell.state_dict()
    if set(own) != set(state):
        raise ValueError(f"load_checkpoint: the weights in {str(path)!r} do not fit its config: "
                         f"missing {sorted(set(own) - set(state))}, unexpected {sorted(set(state) - set(own))}")
    for k, v in own.items():
        if state[k].shape != v.shape or state[k].dtype != v.dtype:
            raise ValueError(f"load_checkpoint: the weights in {str(path)!r} do not fit its config: {k} is "
                             f"{state[k].dtype} {tuple(state[k].shape)}, the model needs {v.dtype} {tuple(v.shape)}")
    bad = [k for k, v in state.items() if k.endswith("_scale") and k.startswith("features.") and not bool((v > 0).all())]
    if bad:
        raise ValueError(f"load_checkpoint: {str(path)!r} is corrupt: its normalisation scales {bad} must be > 0")
    model = LSTMWorldModel.from_config(dict(config))  # now of the size of the weights the file holds
    model.load_state_dict(state)
    model.eval()
    if return_extra:
        return model, dict(extra)
    return model
