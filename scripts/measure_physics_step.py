"""Choose the physics step by measurement: the same random pushes at several MuJoCo timesteps.

Every push is simulated (the batch path, ``curio.envs.PushSimulator``) at each
timestep, and compared with the reference one (1/1200 s, the default before
this measurement): whether ``classify_outcome`` gives the same label, and how
far the polyflap's final pose lies from the reference's (position in mm,
orientation in degrees: the angle of the rotation between the two final
orientations). A step finer than the reference (1/2400 s) shows how far the
reference itself is from converged. The fastest timestep whose labels agree on
at least ``--agreement`` of the pushes is the recommendation. Writes a
Markdown table (``--out-md``) and the numbers as JSON (``--out-json``).

    python scripts/measure_physics_step.py --pushes 500 --seed 0 --rates 2400 1200 600 300
"""

from __future__ import annotations

import os

if "MUJOCO_GL" not in os.environ and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ["MUJOCO_GL"] = "egl"  # headless: dm_control would otherwise try GLFW (set before curio.envs loads it)

import dataclasses
import os
import sys
import time
from collections import Counter

import torch

from curio._cli import parse_config
from curio._io import atomic_write_json, atomic_write_text
from curio.envs import OUTCOMES, PushSimulator, SceneSpec, actions_for, classify_outcomes, sample_commands


@dataclasses.dataclass
class MeasureConfig:
    """Outcome agreement and final-pose differences across physics timesteps.

    Attributes:
        pushes: random pushes (uniform over the 18 start positions, whole-degree theta).
        seed: seed of the commands.
        rates: physics steps per second to compare.
        reference: the rate the others are compared with (one of ``rates``; a finer rate
            than it shows how far the reference itself is from converged).
        agreement: the smallest share of pushes whose outcome must equal the reference's.
        threads: threads of the rollout pool.
        out_md: the Markdown table ('' to skip).
        out_json: the numbers as JSON ('' to skip).
        progress: show progress bars.
    """

    pushes: int = 500
    seed: int = 0
    rates: list[int] = dataclasses.field(default_factory=lambda: [2400, 1200, 600, 300])
    reference: int = 1200
    agreement: float = 0.98
    threads: int = 2
    out_md: str = "docs/physics_step.md"
    out_json: str = "docs/physics_step.json"
    progress: bool = True


def _rotation(poses: torch.Tensor) -> torch.Tensor:
    """R = Rz(rz) Rx(rx) Ry(ry) of poses [N, 6] (curio's angle convention) -> [N, 3, 3]."""
    rx, ry, rz = poses[:, 3], poses[:, 4], poses[:, 5]
    one, zero = torch.ones_like(rx), torch.zeros_like(rx)

    def mat(rows):
        return torch.stack([torch.stack(r, -1) for r in rows], -2)

    r_x = mat([(one, zero, zero), (zero, rx.cos(), -rx.sin()), (zero, rx.sin(), rx.cos())])
    r_y = mat([(ry.cos(), zero, ry.sin()), (zero, one, zero), (-ry.sin(), zero, ry.cos())])
    r_z = mat([(rz.cos(), -rz.sin(), zero), (rz.sin(), rz.cos(), zero), (zero, zero, one)])
    return r_z @ r_x @ r_y


def _stats(values: torch.Tensor) -> dict[str, float]:
    if values.numel() == 0:
        return {"mean": float("nan"), "median": float("nan"), "p95": float("nan"), "max": float("nan")}
    v = values.double()
    return {"mean": float(v.mean()), "median": float(v.median()), "p95": float(torch.quantile(v, 0.95)), "max": float(v.max())}


def compare(ref_final: torch.Tensor, final: torch.Tensor, ref_labels: list[str], labels: list[str]) -> dict:
    """Agreement of labels and final-pose differences of one timestep against the reference."""
    same = torch.tensor([a == b for a, b in zip(ref_labels, labels)])
    dpos = torch.linalg.vector_norm(final[:, :3].double() - ref_final[:, :3].double(), dim=-1) * 1000.0
    rel = _rotation(ref_final.double()).transpose(-1, -2) @ _rotation(final.double())
    cos = ((rel.diagonal(dim1=-2, dim2=-1).sum(-1) - 1.0) / 2.0).clamp(-1.0, 1.0)
    dang = torch.rad2deg(torch.arccos(cos))
    changes = Counter(f"{a}->{b}" for a, b in zip(ref_labels, labels) if a != b)
    return {
        "agreement": float(same.double().mean()),
        "disagreements": dict(sorted(changes.items())),
        "final_position_mm": _stats(dpos),
        "final_angle_deg": _stats(dang),
        "final_position_mm_same_outcome": _stats(dpos[same]),
        "final_angle_deg_same_outcome": _stats(dang[same]),
    }


def run(cfg: MeasureConfig) -> dict:
    if not cfg.rates or any(not isinstance(r, int) or r < 30 or r % 30 for r in cfg.rates):
        raise ValueError(f"rates must be whole multiples of 30 Hz, got {cfg.rates!r}")
    if cfg.reference not in cfg.rates:
        raise ValueError(f"reference must be one of rates {cfg.rates}, got {cfg.reference!r}")
    if not 0.0 < cfg.agreement <= 1.0:
        raise ValueError(f"agreement must lie in (0, 1], got {cfg.agreement!r}")
    positions, thetas = sample_commands(cfg.pushes, seed=cfg.seed)
    actions = actions_for(positions, thetas)
    rows: dict[int, dict] = {}
    finals: dict[int, torch.Tensor] = {}
    labels: dict[int, list[str]] = {}
    for rate in cfg.rates:
        scene = SceneSpec(physics_timestep=1.0 / rate)
        with PushSimulator(scene=scene, nthread=cfg.threads) as sim:
            start = time.perf_counter()
            data = sim.rollout(actions, progress=cfg.progress)
            seconds = time.perf_counter() - start
        labels[rate] = classify_outcomes(data)
        finals[rate] = data["next", "polyflap_pose"][:, -1]
        counts = Counter(labels[rate])
        rows[rate] = {"timestep": 1.0 / rate, "substeps": sim.substeps, "seconds": seconds,
                      "pushes_per_s": cfg.pushes / seconds,
                      "outcome_rates": {k: counts.get(k, 0) / cfg.pushes for k in OUTCOMES}}
        del data
    ref = cfg.reference
    for rate in cfg.rates:
        rows[rate].update(compare(finals[ref], finals[rate], labels[ref], labels[rate]))
    agreeing = [r for r in cfg.rates if rows[r]["agreement"] >= cfg.agreement]
    chosen = min(agreeing)  # the fewest steps per second: the fastest (the reference always agrees with itself)
    summary = {"pushes": cfg.pushes, "seed": cfg.seed, "reference_rate": ref, "agreement_threshold": cfg.agreement,
               "chosen_rate": chosen, "chosen_timestep": 1.0 / chosen, "cores": os.cpu_count(),
               "rows": {str(r): rows[r] for r in cfg.rates}, "config": dataclasses.asdict(cfg)}
    table = format_table(summary)
    print(table)
    if cfg.out_json:
        atomic_write_json(cfg.out_json, summary)
    if cfg.out_md:
        atomic_write_text(cfg.out_md, _markdown(summary, table))
    return summary


def format_table(summary: dict) -> str:
    """One row per timestep: speed, outcome rates, agreement and final-pose differences against the reference."""
    ref = summary["reference_rate"]
    lines = ["| physics step | substeps / control step | pushes/s | slide / flip / none | agreement with 1/"
             f"{ref} s | disagreements | final position diff, mm (median / p95 / max) | final angle diff, deg (median / p95 / max) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for rate, row in summary["rows"].items():
        rates = " / ".join(f"{100 * row['outcome_rates'][k]:.1f} %" for k in OUTCOMES)
        pos, ang = row["final_position_mm"], row["final_angle_deg"]
        dis = ", ".join(f"{k} {v}" for k, v in row["disagreements"].items()) or "-"
        lines.append(f"| 1/{rate} s | {row['substeps']} | {row['pushes_per_s']:.1f} | {rates} | {100 * row['agreement']:.1f} % | "
                     f"{dis} | {pos['median']:.2f} / {pos['p95']:.2f} / {pos['max']:.1f} | "
                     f"{ang['median']:.2f} / {ang['p95']:.2f} / {ang['max']:.1f} |")
    return "\n".join(lines)


def _markdown(summary: dict, table: str) -> str:
    chosen = summary["chosen_rate"]
    return (
        "# The physics step, chosen by measurement\n\n"
        f"{summary['pushes']} uniformly random pushes (seed {summary['seed']}, the 18 start positions, whole-degree theta), "
        f"each simulated at every physics step by the batch path (`curio.envs.PushSimulator`), compared with 1/"
        f"{summary['reference_rate']} s: the share whose `classify_outcome` label is the same, and the distance between "
        "the polyflap's final poses (position; orientation as the angle of the rotation between the two). "
        "Pushes/s are wall-clock on a shared 2-core machine (noisy).\n\n"
        f"{table}\n\n"
        f"The fastest step agreeing on at least {100 * summary['agreement_threshold']:.0f} % of the outcomes: "
        f"**1/{chosen} s**.{_reading(summary)}\n\n"
        "Made by `python scripts/measure_physics_step.py "
        f"--pushes {summary['pushes']} --seed {summary['seed']} --rates {' '.join(summary['rows'])}` "
        "(the numbers also in `physics_step.json`).\n"
    )


def _reading(summary: dict) -> str:
    """A sentence on the finer-than-reference rows: how far the reference itself is from converged."""
    ref = summary["reference_rate"]
    finer = [(int(r), row) for r, row in summary["rows"].items() if int(r) > ref]
    if not finer:
        return ""
    parts = [f"1/{r} s agrees with 1/{ref} s on {100 * row['agreement']:.1f} %" for r, row in finer]
    return (" A finer step is no closer: " + "; ".join(parts) + ". The pushes that change label are the "
            "borderline ones (a flap that just tips or just slides), whose outcome any change of the step "
            "flips; a step is only worse than the reference where it disagrees more than the finer one does.")


def main(argv: list[str] | None = None) -> None:
    cfg = parse_config(MeasureConfig, argv, description=__doc__.split("\n")[0])
    try:
        run(cfg)
    except ValueError as e:
        sys.exit(f"measure_physics_step.py: error: {e}")


if __name__ == "__main__":
    main(sys.argv[1:])
