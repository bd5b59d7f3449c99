"""curio: curiosity-driven learning of pushing affordances, TorchRL-native.

An open-source implementation of Roa & Kruijff, "Offline and active
gradient-based learning strategies in a pushing scenario": a simulated arm
pushes a polyflap (:mod:`curio.envs`), an LSTM world model predicts the
polyflap poses a push causes (:mod:`curio.world_models`), and Intelligent
Adaptive Curiosity picks pushes by learning progress (:mod:`curio.intrinsic`).
"""

from __future__ import annotations

import logging

__version__ = "0.1.0"

from curio._engine import Engine, LocalEngine, RayEngine, make_engine  # noqa: E402  (no heavy imports: Ray loads lazily)

# curio logs through logging.getLogger("curio.<package>"); it prints nothing unless the application configures logging.
logging.getLogger("curio").addHandler(logging.NullHandler())

__all__ = ["__version__", "Engine", "LocalEngine", "RayEngine", "make_engine"]
