"""curio: curiosity-driven learning of pushing affordances, TorchRL-native.

An open-source implementation of Roa & Kruijff, "Offline and active
gradient-based learning strategies in a pushing scenario": a simulated arm
pushes a polyflap (:mod:`curio.envs`), an LSTM world model predicts the
polyflap poses a push causes (:mod:`curio.world_models`), and Intelligent
Adaptive Curiosity picks pushes by learning progress (:mod:`curio.intrinsic`).
"""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__"]
