"""ALP-GMM: absolute learning progress fitted by a Gaussian mixture (Portelas et al., CoRL 2019).

The teacher algorithm of Portelas, Colas, Hofmann & Oudeyer, "Teacher algorithms
for curriculum learning of Deep RL in continuously parameterized environments"
(CoRL 2019), the ``ALP-GMM`` of TeachMyAgent, as a :class:`~curio.intrinsic.Chooser`
that knows no regions:

* **Absolute learning progress** of a push: ``|e - e_old|``, where ``e`` is
  its prediction error and ``e_old`` the error of the nearest earlier command
  (Euclidean, in the box scaled to ``[0, 1]^d``); 0 for the first push.
* Every ``fit_every`` pushes, once ``warmup`` pushes are in, a scikit-learn
  ``GaussianMixture`` (full covariances) is fitted to the last ``window``
  points ``(scaled command, ALP)``, with 2 to ``max_components`` components;
  the fit with the lowest AIC is kept, as the reference implementation does.
* :meth:`AlpGmm.sample` draws a uniformly random command with probability
  ``random`` (and always before the first fit); otherwise it chooses a
  component with probability proportional to its mean ALP, draws a point
  from that component's Gaussian over the command dimensions and returns the
  nearest of ``n_candidates`` commands of the command space (so that the push
  is one the space can execute, e.g. from one of its start positions).

Every random draw comes from streams derived from ``seed`` and what each is
for (:func:`curio.seeds.stream_seed`): the choices and Gaussian draws, the
candidates, and each fit's initialisation (from the fit's number). The state
(:meth:`AlpGmm.state_dict`) holds them all, with the history and the fitted
mixture, so that a restored chooser continues exactly.

scikit-learn is an optional dependency: ``pip install 'curio[alp]'``.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.util
import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch
from torch import Tensor

from curio._checks import is_int, is_real
from curio.seeds import stream_seed
from curio.intrinsic._registry import Option, register

__all__ = ["AlpGmm", "AlpGmmOptions"]

_KIND = "alp_gmm"


def _require_sklearn() -> None:
    if importlib.util.find_spec("sklearn") is None:
        raise ValueError("ALP-GMM fits scikit-learn's GaussianMixture, which is not installed: "
                         "pip install 'curio[alp]' (or scikit-learn)")


@dataclasses.dataclass(frozen=True)
class AlpGmmOptions:
    """Settings of :class:`AlpGmm` (the reference's values in brackets where they differ).

    Attributes:
        random: probability of a uniformly random command, in ``[0, 1]`` (0.2).
        fit_every: pushes between two fits of the mixture (an int >= 1; 250 in the reference, whose runs are
            far longer).
        warmup: pushes before the first fit, all random (an int >= 2; the reference's 500 random tasks).
        window: the last this many pushes are fitted (an int >= 2; 500).
        max_components: the fits try 2 to this many components (an int >= 2; 10).
        n_candidates: commands of the space among which a Gaussian draw's nearest is returned (an int >= 1).
    """

    random: float = 0.2
    fit_every: int = 20
    warmup: int = 20
    window: int = 200
    max_components: int = 6
    n_candidates: int = 1000

    def __post_init__(self) -> None:
        if not is_real(self.random) or not 0.0 <= self.random <= 1.0:
            raise ValueError(f"AlpGmmOptions.random must be a number in [0, 1], got {self.random!r}")
        for name, low in (("fit_every", 1), ("warmup", 2), ("window", 2), ("max_components", 2), ("n_candidates", 1)):
            v = getattr(self, name)
            if not is_int(v) or v < low:
                raise ValueError(f"AlpGmmOptions.{name} must be an int >= {low}, got {v!r}")
        object.__setattr__(self, "random", float(self.random))


class AlpGmm:
    """ALP-GMM over a box of commands (see the module's docstring).

    Args:
        low: lower corner of the command box ``[d]``.
        high: upper corner ``[d]``, above ``low`` in every dimension.
        options: its settings (default :class:`AlpGmmOptions`).
        seed: the seed its streams derive from (an int >= 0).
        candidate_sampler: ``fn(n, generator) -> Tensor [n, d]``, the command space's own commands (e.g.
            ``space.sampler``); None: uniform in the box.

    Attributes:
        partition: the region tree the learner's models should follow, as a factory
            (:class:`~curio.intrinsic.RegionLearner` reads it when given no ``partition``;
            the spec ``alp_gmm(partition=...)`` sets it), or None: the learner's default tree.
        alps: the absolute learning progress of every push so far, in order.
        n_fits: how many times the mixture was fitted.

    Raises:
        ValueError: a malformed box, options or seed, or scikit-learn is not installed.

    Examples:
        >>> import torch
        >>> teacher = AlpGmm(torch.zeros(1), torch.ones(1), AlpGmmOptions(warmup=4, fit_every=4), seed=0)
        >>> noise = torch.Generator().manual_seed(0)
        >>> for i in range(12):  # the error keeps changing on the left, not on the right
        ...     c = teacher.sample()
        ...     _ = teacher.update(c, c.view(1, 1), float(torch.rand((), generator=noise) * 2) if c < 0.5 else 1.0)
        >>> teacher.n_fits, teacher.alps[0]
        (3, 0.0)
    """

    stateless_choice = False

    def __init__(self, low: Tensor, high: Tensor, options: AlpGmmOptions | None = None, *, seed: int = 0,
                 candidate_sampler: Callable[[int, torch.Generator], Tensor] | None = None) -> None:
        _require_sklearn()
        if options is not None and not isinstance(options, AlpGmmOptions):
            raise ValueError(f"options must be None or an AlpGmmOptions, got {type(options).__name__}")
        low, high = torch.as_tensor(low, dtype=torch.float64), torch.as_tensor(high, dtype=torch.float64)
        if low.ndim != 1 or low.shape != high.shape or not len(low) or not bool((low < high).all()) \
                or not bool(torch.isfinite(low).all() and torch.isfinite(high).all()):
            raise ValueError(f"low and high must be finite 1-D tensors [d] with low < high, got {low.tolist()} and "
                             f"{high.tolist()}")
        if not is_int(seed) or seed < 0:
            raise ValueError(f"seed must be an int >= 0, got {seed!r}")
        if candidate_sampler is not None and not callable(candidate_sampler):
            raise ValueError(f"candidate_sampler must be None or a callable (n, generator) -> Tensor [n, d], got "
                             f"{type(candidate_sampler).__name__}")
        self.low, self.high, self.options, self.seed = low, high, options or AlpGmmOptions(), int(seed)
        self.candidate_sampler = candidate_sampler
        self._rng = np.random.default_rng(stream_seed(self.seed, "alp_gmm", "choice"))
        self._gen = torch.Generator().manual_seed(stream_seed(self.seed, "alp_gmm", "candidates"))
        self._commands: list[list[float]] = []  # scaled to [0, 1]^d
        self._errors: list[float] = []
        self.alps: list[float] = []
        self._mixture: dict[str, Tensor] | None = None  # weights [k], means [k, d + 1], covariances [k, d + 1, d + 1]
        self.n_fits = 0
        self.last_sample_random: bool | None = None
        self.partition: Callable[..., Any] | None = None

    @property
    def dim(self) -> int:
        """Size ``d`` of a command."""
        return len(self.low)

    def _scale(self, commands: Tensor) -> Tensor:
        return (commands.to(torch.float64) - self.low) / (self.high - self.low)

    def _draw(self, n: int) -> Tensor:
        if self.candidate_sampler is None:
            return self.low + (self.high - self.low) * torch.rand(n, self.dim, generator=self._gen, dtype=torch.float64)
        out = self.candidate_sampler(n, self._gen)
        if not isinstance(out, Tensor) or out.shape != (n, self.dim):
            raise ValueError(f"candidate_sampler must return a tensor [{n}, {self.dim}], got "
                             f"{tuple(out.shape) if isinstance(out, Tensor) else type(out).__name__}")
        return out.to(torch.float64)

    def sample(self) -> Tensor:
        """The next command ``[d]``: random with probability ``random`` (or before the first fit), else drawn from
        a component chosen in proportion to its mean ALP, snapped to the nearest candidate command."""
        is_random = self._mixture is None or bool(self._rng.random() < self.options.random)
        self.last_sample_random = is_random
        if is_random:
            return self._draw(1)[0]
        weights, means, covs = (self._mixture[k].numpy() for k in ("weights", "means", "covariances"))
        interest = np.clip(means[:, -1], 0.0, None)
        p = interest / interest.sum() if interest.sum() > 0 else weights / weights.sum()
        k = int(self._rng.choice(len(p), p=p))
        d = self.dim
        point = self._rng.multivariate_normal(means[k, :d], covs[k, :d, :d])
        cands = self._draw(self.options.n_candidates)
        nearest = int(((self._scale(cands) - torch.from_numpy(np.clip(point, 0.0, 1.0))) ** 2).sum(-1).argmin())
        return cands[nearest]

    def update(self, command: Tensor, outcome: Tensor, error: float | Tensor) -> float:
        """Records a push: its command ``[d]``, outcome (not read) and error; returns its ALP."""
        c = torch.as_tensor(command, dtype=torch.float64)
        if c.shape != (self.dim,) or not bool(torch.isfinite(c).all()):
            raise ValueError(f"command must be a finite tensor [{self.dim}], got {tuple(c.shape)}")
        e = float(error)
        if not math.isfinite(e) or e < 0:
            raise ValueError(f"error must be a finite number >= 0, got {error!r}")
        x = self._scale(c)
        if self._commands:
            past = torch.tensor(self._commands, dtype=torch.float64)
            alp = abs(e - self._errors[int(((past - x) ** 2).sum(-1).argmin())])
        else:
            alp = 0.0
        self._commands.append(x.tolist())
        self._errors.append(e)
        self.alps.append(alp)
        n = len(self._errors)
        if n >= self.options.warmup and (n - self.options.warmup) % self.options.fit_every == 0:
            self._fit()
        return alp

    def _fit(self) -> None:
        from sklearn.mixture import GaussianMixture

        w = self.options.window
        data = np.concatenate([np.asarray(self._commands[-w:]), np.asarray(self.alps[-w:])[:, None]], axis=1)
        best, best_aic = None, math.inf
        for k in range(2, max(2, min(self.options.max_components, len(data) // 2)) + 1):
            state = stream_seed(self.seed, "alp_gmm", "fit", self.n_fits, k) % 2**32
            gmm = GaussianMixture(n_components=k, covariance_type="full", random_state=state).fit(data)
            aic = gmm.aic(data)
            if aic < best_aic:
                best, best_aic = gmm, aic
        self.n_fits += 1
        if best is not None:
            self._mixture = {"weights": torch.from_numpy(best.weights_.copy()),
                             "means": torch.from_numpy(best.means_.copy()),
                             "covariances": torch.from_numpy(best.covariances_.copy())}

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        """Options, box, history, the fitted mixture and every stream's state (tensors and plain values)."""
        return {"kind": _KIND, "options": dataclasses.asdict(self.options), "seed": self.seed,
                "low": self.low.clone(), "high": self.high.clone(),
                "commands": [list(c) for c in self._commands], "errors": list(self._errors), "alps": list(self.alps),
                "mixture": None if self._mixture is None else {k: v.clone() for k, v in self._mixture.items()},
                "n_fits": self.n_fits, "last_sample_random": self.last_sample_random,
                "rng": self._rng.bit_generator.state, "generator": self._gen.get_state()}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restores a :meth:`state_dict` of an ALP-GMM with the same options, seed and box; it then continues
        exactly as the original.

        Raises:
            ValueError: ``state`` is not such a state (another configuration's included); nothing changes then.
        """
        if not isinstance(state, Mapping) or state.get("kind") != _KIND:
            raise ValueError(f"state must be an AlpGmm state_dict (kind {_KIND!r}), got "
                             f"{state.get('kind') if isinstance(state, Mapping) else type(state).__name__!r}")
        if state.get("options") != dataclasses.asdict(self.options) or state.get("seed") != self.seed:
            raise ValueError(f"state is of an AlpGmm with other options or seed ({state.get('options')}, seed "
                             f"{state.get('seed')!r}) than this one's ({dataclasses.asdict(self.options)}, seed {self.seed})")
        low, high = state.get("low"), state.get("high")
        if not (isinstance(low, Tensor) and isinstance(high, Tensor) and torch.equal(low, self.low)
                and torch.equal(high, self.high)):
            raise ValueError("state is of an AlpGmm over another box")
        commands, errors, alps = state.get("commands"), state.get("errors"), state.get("alps")
        if not (isinstance(commands, list) and isinstance(errors, list) and isinstance(alps, list)
                and len(commands) == len(errors) == len(alps)
                and all(isinstance(c, list) and len(c) == self.dim for c in commands)
                and all(is_real(v) and math.isfinite(v) and v >= 0 for v in [*errors, *alps])):
            raise ValueError(f"state's commands [n, {self.dim}], errors [n] and alps [n] must be lists of one length "
                             "of finite numbers (errors and alps >= 0)")
        mixture = state.get("mixture")
        if mixture is not None and not (isinstance(mixture, Mapping) and set(mixture) == {"weights", "means", "covariances"}
                                        and all(isinstance(v, Tensor) for v in mixture.values())
                                        and mixture["means"].shape[-1] == self.dim + 1):
            raise ValueError(f"state's mixture must be None or weights [k], means [k, {self.dim + 1}] and covariances")
        n_fits, last = state.get("n_fits"), state.get("last_sample_random")
        if not is_int(n_fits) or n_fits < 0 or last not in (None, True, False):
            raise ValueError("state's n_fits must be an int >= 0 and its last_sample_random None or a bool")
        rng = np.random.default_rng()
        gen = torch.Generator()
        try:
            rng.bit_generator.state = state["rng"]
            gen.set_state(state["generator"])
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise ValueError(f"state's random streams are malformed ({exc})") from None
        self._rng, self._gen = rng, gen
        self._commands, self._errors, self.alps = [list(c) for c in commands], list(errors), list(alps)
        self._mixture = None if mixture is None else {k: v.clone() for k, v in mixture.items()}
        self.n_fits, self.last_sample_random = int(n_fits), last

    def __repr__(self) -> str:
        return f"AlpGmm(dim={self.dim}, {self.options}, seed={self.seed}, n_samples={len(self._errors)}, n_fits={self.n_fits})"


def _factory(options: AlpGmmOptions, partition: Any, low: Tensor, high: Tensor, *, seed: int,
             candidate_sampler: Any = None, **_learner_options: Any) -> AlpGmm:
    """An :class:`AlpGmm` as a :class:`~curio.intrinsic.RegionLearner` factory builds it (the learner's kappa,
    windows, epsilon and n_candidates are IAC's: ALP-GMM has its own)."""
    chooser = AlpGmm(low, high, options, seed=seed, candidate_sampler=candidate_sampler)
    chooser.partition = partition
    return chooser


def _build(options: Mapping[str, Any], context: Mapping[str, Any]) -> Any:
    from curio.intrinsic._parts import RegionTree

    _require_sklearn()
    counts = {}
    for key in ("fit_every", "warmup", "window"):
        if not float(options[key]).is_integer():
            raise ValueError(f"alp_gmm: {key} must be a whole number of pushes, got {options[key]!r}")
        counts[key] = int(options[key])
    settings = AlpGmmOptions(random=options["random"], **counts)
    partition = {None: _one_region, "iac": RegionTree,
                 "errors": functools.partial(RegionTree, split="errors")}[options["partition"]]
    return functools.partial(_factory, settings, partition)


def _one_region(low: Tensor, high: Tensor, **_learner_options: Any) -> Any:
    """A partition factory: one region for ever, whatever the learner's kappa."""
    from curio.intrinsic._parts import RegionTree

    return RegionTree(low, high)


_defaults = AlpGmmOptions()
register(
    "alp_gmm",
    _build,
    options={
        "random": Option(_defaults.random, number=(0.0, 1.0), doc="share of random pushes"),
        "fit_every": Option(float(_defaults.fit_every), number=(1.0, 1e6), doc="pushes between two fits"),
        "warmup": Option(float(_defaults.warmup), number=(2.0, 1e6), doc="random pushes before the first fit"),
        "window": Option(float(_defaults.window), number=(2.0, 1e6), doc="the last pushes fitted"),
        "partition": Option("iac", words=(None, "iac", "errors"),
                            doc="the region models' tree: one region, IAC's (Gamma on outcomes) or on errors"),
    },
    description="ALP-GMM (Portelas et al. 2019): a Gaussian mixture over (command, absolute learning progress)",
    tags=("learning_progress", "no_regions"),
)
