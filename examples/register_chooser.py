"""A chooser of one's own, registered from outside curio and run by its spec.

``FarthestFirst`` is an interest model of this script's own: each push goes to
the command, among some drawn from the space, farthest from every command
pushed so far (a cover of the command space, with no curiosity at all). It
implements :class:`curio.intrinsic.Chooser` (``sample``, ``update``,
``state_dict``, ``load_state_dict``), so :func:`curio.intrinsic.register`
adds it under the name ``farthest`` with one option, and from then on a spec
such as ``farthest(candidates=50)`` names it like any of curio's models: the
script runs a short active loop on the push with it, and one with
``alp_gmm`` (ALP-GMM, registered by curio the same way), through
:func:`curio.intrinsic.interest_from_spec` and
:func:`curio.experiments.push_region_learner`.

Run: ``PYTHONPATH=$PWD python examples/register_chooser.py [--pushes 12] [--seed 0]``.
"""

from __future__ import annotations

import argparse
import functools

import torch

from curio.envs import EPISODE_STEPS, make_push_env
from curio.experiments import push_region_learner
from curio.intrinsic import CuriosityPolicy, LearnerOptions, Option, interest_from_spec, register


class FarthestFirst:
    """Each command is the one, of ``candidates`` drawn from the space, farthest from all commands so far."""

    def __init__(self, low, high, *, candidates: int, seed: int, candidate_sampler, **_learner_options) -> None:
        self.low, self.high, self.candidates = low.double(), high.double(), candidates
        self.sampler, self.generator = candidate_sampler, torch.Generator().manual_seed(seed)
        self.seen: list[torch.Tensor] = []

    def _scaled(self, c: torch.Tensor) -> torch.Tensor:
        return (c.double() - self.low) / (self.high - self.low)

    def sample(self) -> torch.Tensor:
        cands = self.sampler(self.candidates, self.generator)
        if not self.seen:
            return cands[0]
        gap = torch.cdist(self._scaled(cands), self._scaled(torch.stack(self.seen))).min(1).values
        return cands[int(gap.argmax())]

    def update(self, command, outcome, error) -> None:
        self.seen.append(command.clone())

    def state_dict(self) -> dict:
        return {"candidates": self.candidates, "generator": self.generator.get_state(), "seen": list(self.seen)}

    def load_state_dict(self, state: dict) -> None:
        if state.get("candidates") != self.candidates:
            raise ValueError(f"state is of a FarthestFirst with {state.get('candidates')} candidates, not {self.candidates}")
        self.generator.set_state(state["generator"])
        self.seen = [c.clone() for c in state["seen"]]


register("farthest", lambda options, context: functools.partial(FarthestFirst, candidates=int(options["candidates"])),
         options={"candidates": Option(100.0, number=(1.0, 1e6), doc="commands drawn per choice")},
         description="farthest first: the drawn command farthest from every earlier one (a cover, no curiosity)",
         tags=("baseline",), replace=True)


def run(spec: str, pushes: int = 12, seed: int = 0) -> list[dict]:
    """A short loop of the interest model ``spec``: the learner's history."""
    env = make_push_env()
    learner = push_region_learner(env, seed=seed, interest=interest_from_spec(spec),
                                  options=LearnerOptions(kappa=4, updates_per_push=2, batch_size=4))
    policy = CuriosityPolicy(learner)
    for _ in range(pushes):
        learner.observe(env.rollout(EPISODE_STEPS, policy))
    return learner.history


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pushes", type=int, default=12)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    for spec in ("farthest(candidates=50)", "alp_gmm(warmup=4, fit_every=4)"):
        history = run(spec, args.pushes, args.seed)
        positions = sorted({h["position"] for h in history})
        print(f"{spec}: {len(history)} pushes from {len(positions)} start positions {positions}, "
              f"{history[-1]['n_regions']} regions, mean error {sum(h['error'] for h in history) / len(history):.3f}")


if __name__ == "__main__":
    main()
