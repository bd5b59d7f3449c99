"""A grid of sampled polyflaps, a row per named family, each at rest on the table: OUT/polyflaps.png.

Each row holds ``--per-family`` members of one family drawn by
``sample_polyflaps(n, family=..., seed=--seed)``, rendered offscreen by
:func:`curio.envs.render_polyflap`; each picture is titled with the member's
fold angle. The default writes the figure of docs/objects.md.

    python scripts/render_polyflaps.py --per-family 4 --seed 0 --out docs/artefacts/objects
"""

from __future__ import annotations

import os

if "MUJOCO_GL" not in os.environ and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ["MUJOCO_GL"] = "egl"  # headless: dm_control would otherwise try GLFW (set before curio.envs loads it)

import dataclasses
import io
import sys
from pathlib import Path

from tqdm import tqdm

from curio._cli import check_fields, parse_config
from curio._io import atomic_write
from curio.envs import FAMILIES, render_polyflap, sample_polyflaps


@dataclasses.dataclass
class RenderPolyflapsConfig:
    """Render members of each family of polyflaps.

    Attributes:
        per_family: members shown per family (a row each).
        seed: the sampler's seed.
        width: width of each picture in pixels.
        height: height of each picture in pixels.
        out: folder of polyflaps.png.
        progress: show a progress bar.
    """

    per_family: int = 4
    seed: int = 0
    width: int = 200
    height: int = 150
    out: str = "docs/artefacts/objects"
    progress: bool = True


def main(argv: list[str] | None = None) -> Path:
    cfg = parse_config(RenderPolyflapsConfig, argv, __doc__.splitlines()[0])
    try:
        check_fields(cfg, {"per_family": "int>=1<=8", "seed": "int>=0", "width": "int>=16<=640",
                           "height": "int>=16<=480", "out": "str", "progress": "bool"})
    except ValueError as e:
        sys.exit(f"render_polyflaps.py: error: {e}")
    # a Figure, not pyplot: the caller's plotting backend stays as it is
    from matplotlib.figure import Figure
    from PIL import Image

    families = list(FAMILIES)
    fig = Figure(figsize=(cfg.per_family * cfg.width / 100, len(families) * (cfg.height + 30) / 100), dpi=100)
    axes = fig.subplots(len(families), cfg.per_family, squeeze=False)
    jobs = [(r, family, k, pf) for r, family in enumerate(families)
            for k, pf in enumerate(sample_polyflaps(cfg.per_family, family=family, seed=cfg.seed))]
    for r, family, k, pf in tqdm(jobs, desc="render", disable=not cfg.progress):
        ax = axes[r][k]
        ax.imshow(render_polyflap(pf, width=cfg.width, height=cfg.height))
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(f"fold {pf.fold_angle_deg:.0f} deg", fontsize=8)
        if k == 0:
            ax.set_ylabel(family, fontsize=9)
    fig.tight_layout(pad=0.3)
    out = Path(cfg.out) / "polyflaps.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png")
    picture = Image.open(buffer).convert("RGB").quantize(colors=128)  # a palette keeps the file small
    atomic_write(out, lambda tmp: picture.save(tmp, format="png", optimize=True))
    print(f"wrote {out} ({out.stat().st_size / 1000:.0f} kB)")
    return out


if __name__ == "__main__":
    main(sys.argv[1:])
