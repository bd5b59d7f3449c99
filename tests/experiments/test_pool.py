"""Paired comparisons pooled over runs that differ only in their seeds (curio.experiments._pool), and its script."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from matplotlib.image import imread

from curio.envs import Scenario, load_dataset
from curio.experiments import (
    CuriosityConfig,
    geometric_ratio,
    load_loop_result,
    paired,
    plot_pooled,
    pooled_comparison,
    push_positions,
    run_curiosity_experiment,
)

REPO = Path(__file__).resolve().parents[2]


def _cfg(out: Path, **kw) -> CuriosityConfig:
    base = dict(out=str(out), scenario="distractor", seeds=1, d0_size=8, test_size=12, iterations=4,
                offline_max_epochs=2, workers=1, kappa=3, n_candidates=20, updates_per_push=1, batch_size=2,
                consolidate_epochs=0, curve_every=2, budgets=(2, 4), bootstrap_resamples=100, checkpoint_every=2,
                methods=("active", "random_regions"), progress=False)
    return CuriosityConfig(**{**base, **kw})


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two real runs of the distractor scenario: seed 0, and seeds 1-2 with a third method."""
    root = tmp_path_factory.mktemp("pool")
    a, b = root / "a", root / "b"
    run_curiosity_experiment(_cfg(a))
    run_curiosity_experiment(_cfg(b, seeds=2, seed_offset=1, methods=("active", "random", "random_regions")))
    return a, b


def _learnable_at(run: Path, method: str, seed: int, at: int) -> float:
    """What a loop's own files say: its mean held-out error on the learnable pushes at ``at`` pushes."""
    test = load_dataset(run / "heldout")
    mask = torch.tensor([Scenario.distractor().sector(p) == "learnable" for p in push_positions(test)])
    curve = load_loop_result(run, method, seed)["curve"]
    return float(curve["heldout_sse"][curve["pushes"].tolist().index(at)].double()[mask].mean())


def test_the_pooled_pairs_are_each_runs_own_and_the_pool_is_their_union(runs):
    a, b = runs
    res = pooled_comparison([a, b], "active", "random_regions", resamples=500)
    assert (res["part"], res["at"]) == ("learnable", 4)  # the default budget: the last curve point
    assert [r["seeds"] for r in res["runs"]] == [[0], [1, 2]] and res["pooled"]["seeds"] == [0, 1, 2]
    want = [(run, s, _learnable_at(run, "active", s, 4), _learnable_at(run, "random_regions", s, 4))
            for run, s in ((a, 0), (b, 1), (b, 2))]
    got = [(Path(r["run"]), r["seed"], r["active"], r["random_regions"]) for r in res["per_seed"]]
    assert got == want and all(x > 0 and y > 0 for *_, x, y in want)
    ours, theirs = [w[2] for w in want], [w[3] for w in want]
    assert res["pooled"]["paired"] == paired(ours, theirs, resamples=500)
    assert res["pooled"]["geometric"] == geometric_ratio(ours, theirs, resamples=500)
    assert res["runs"][1]["paired"] == paired(ours[1:], theirs[1:], resamples=500)
    assert [r["ratio"] for r in res["per_seed"]] == pytest.approx([x / y for x, y in zip(ours, theirs)])
    # another part, budget and rival: the values are those of that part at that budget
    at2 = pooled_comparison([b], "active", "random", part="all", at=2, resamples=50)
    r = load_loop_result(b, "random", 2)["curve"]
    assert at2["per_seed"][1]["random"] == pytest.approx(float(r["heldout_sse"][1].double().mean()))


def test_runs_that_cannot_be_pooled_are_refused_by_name(runs, tmp_path):
    a, b = runs
    other = tmp_path / "other"  # a run whose kappa differs: only its config is needed to refuse it
    other.mkdir()
    stored = json.loads((b / "config.json").read_text())
    stored["config"]["kappa"] = 4
    (other / "config.json").write_text(json.dumps(stored))
    cases = [
        (([a, other], "active", "random_regions"), {}, ValueError, r"runs differ in the setting 'kappa': 3 .* 4"),
        (([a, a], "active", "random_regions"), {}, ValueError, "seed 0 is in two runs"),
        (([a, b], "active", "random"), {}, ValueError, r"method 'random' is not one of the methods \['active', 'random_regions'\]"),
        (([a], "active", "active"), {}, ValueError, "rival must differ from reference"),
        (([a], "active", "random_regions"), {"at": 3}, ValueError, r"at must be one of the runs' curve points \[0, 2, 4\]"),
        (([a], "active", "random_regions"), {"part": "easy"}, ValueError, "part must be one of"),
        (([a], "active", "random_regions"), {"resamples": 0}, ValueError, "resamples must be an int >= 1"),
        (([], "active", "random_regions"), {}, ValueError, "at least one run folder"),
        ((str(a), "active", "random_regions"), {}, TypeError, "a sequence of run folders"),
        (([tmp_path / "none"], "active", "random_regions"), {}, FileNotFoundError, "config.json missing"),
    ]
    for args, kw, err, match in cases:
        with pytest.raises(err, match=match):
            pooled_comparison(*args, **kw)


def test_a_part_without_held_out_pushes_is_refused(tmp_path):
    run = tmp_path / "paper"
    run_curiosity_experiment(_cfg(run, scenario="paper", test_size=4, iterations=2, budgets=(2,)))
    assert pooled_comparison([run], "active", "random_regions", part="all", resamples=50)["pooled"]["paired"]["n"] == 1
    with pytest.raises(ValueError, match="part 'trivial' has no held-out pushes"):
        pooled_comparison([run], "active", "random_regions", part="trivial")


def test_the_plot_of_the_per_seed_ratios_is_written_whole_or_refused(runs, tmp_path):
    a, b = runs
    res = pooled_comparison([a, b], "active", "random_regions", resamples=100)
    path = plot_pooled(res, tmp_path / "ratios.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and sorted(p.name for p in tmp_path.iterdir()) == ["ratios.png"]
    pixels = imread(path)
    # the figure's size at 110 dpi: (max(5, 0.22 * 3 seeds + 2) + 2.6) x 3.6 inches
    assert pixels.shape == (round(3.6 * 110), round(7.6 * 110), 4)
    assert len(torch.unique(torch.as_tensor(pixels).reshape(-1, 4), dim=0)) > 10  # drawn, not blank
    again = plot_pooled(json.loads(json.dumps(res)), tmp_path / "again.png")  # the JSON it was written to, read back
    assert torch.equal(torch.as_tensor(imread(again)), torch.as_tensor(pixels))  # the same numbers, the same figure
    fewer = plot_pooled({**res, "per_seed": res["per_seed"][:2]}, tmp_path / "fewer.png")
    assert not torch.equal(torch.as_tensor(imread(fewer)), torch.as_tensor(pixels))  # and other numbers another one
    with pytest.raises(ValueError, match="pooled_comparison's output"):
        plot_pooled({"reference": "active"}, tmp_path / "bad.png")
    assert not (tmp_path / "bad.png").exists()


@pytest.mark.slow  # the script end to end; the library calls it makes are tested above in the default suite
def test_the_script_prints_and_writes_the_pooled_comparison(runs, tmp_path):
    a, b = runs
    out, figure = tmp_path / "pool.json", tmp_path / "pool.png"
    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "pool_seeds.py"), "--runs", str(a), str(b),
                           "--reference", "active", "--rival", "random_regions", "--resamples", "200", "--out", str(out),
                           "--figure", str(figure)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert figure.read_bytes()[:4] == b"\x89PNG"
    written = json.loads(out.read_text())
    assert written == json.loads(json.dumps(pooled_comparison([a, b], "active", "random_regions", resamples=200),
                                            default=str))
    pooled = written["pooled"]
    assert f"pooled (3 seeds): {pooled['paired']['reference_mean']:.5f} vs {pooled['paired']['rival_mean']:.5f}" in proc.stdout
    assert f"geometric mean of the ratios {pooled['geometric']['geometric_mean_ratio']:.3f}" in proc.stdout
    assert math.isfinite(pooled["geometric"]["median_ratio"])
    bad = subprocess.run([sys.executable, str(REPO / "scripts" / "pool_seeds.py"), "--runs", str(a), "--part", "easy"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "--part must be one of" in bad.stderr
    none = subprocess.run([sys.executable, str(REPO / "scripts" / "pool_seeds.py")], capture_output=True, text=True,
                          timeout=120)
    assert none.returncode != 0 and "--runs: give at least one run folder" in none.stderr


def _pool_main():
    """scripts/pool_seeds.py's ``main``, imported into this process (its refusals come before any work)."""
    import importlib.util

    name = "_curio_script_pool_seeds"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, REPO / "scripts" / "pool_seeds.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name].main


@pytest.mark.parametrize("runs_arg, error, match", [
    (5, TypeError, "runs must be a sequence of run folders .*got int"),
    (b"/tmp/run", TypeError, "runs must be a sequence of run folders .*got bytes"),
    ([1, 2], TypeError, "runs must hold run folders .*got the item 1"),
    (["a", None], TypeError, "runs must hold run folders .*got the item None"),
])
def test_runs_that_are_not_run_folders_are_refused_by_name(runs_arg, error, match):
    with pytest.raises(error, match=match):
        pooled_comparison(runs_arg, "active", "random_regions")


def test_bad_arguments_of_the_pooled_comparison_are_refused_by_name(runs):
    a, b = runs
    with pytest.raises(TypeError, match="reference must be a str"):
        pooled_comparison([a], 3, "random_regions")
    with pytest.raises(ValueError, match=r"resamples must be an int >= 1 and <= 10000000"):
        pooled_comparison([a], "active", "random_regions", resamples=10**12)


def test_the_plot_refuses_incomplete_or_unplottable_results(runs, tmp_path):
    a, b = runs
    res = pooled_comparison([a, b], "active", "random_regions", resamples=100)

    def bad(edit, match):
        r = json.loads(json.dumps(res))
        edit(r)
        with pytest.raises(ValueError, match=match):
            plot_pooled(r, tmp_path / "bad.png")
        assert not list(tmp_path.iterdir())

    bad(lambda r: r.pop("part"), "without 'part'")
    bad(lambda r: r["pooled"]["geometric"].pop("ci_low"), "without pooled/geometric/'ci_low'")
    bad(lambda r: r["pooled"]["paired"].pop("ratio"), "without pooled/paired/'ratio'")
    bad(lambda r: r["per_seed"][0].pop("seed"), r"without per_seed\[0\]/'seed'")
    bad(lambda r: r["per_seed"][1].pop("ratio"), r"without per_seed\[1\]/'ratio'")
    bad(lambda r: r.update(per_seed=[]), "per_seed must be a non-empty list")
    for value in (0.0, -1.0, float("nan"), float("inf"), "0.5", True):
        bad(lambda r: r["per_seed"][0].update(ratio=value), r"per_seed\[0\]/ratio must be a finite number > 0")
    bad(lambda r: r["pooled"]["geometric"].update(ci_high=float("nan")), "pooled/geometric/ci_high must be a finite")
    bad(lambda r: r["pooled"]["paired"].update(ratio=-0.5), "pooled/paired/ratio must be a finite number > 0")
    (tmp_path / "folder").mkdir()
    with pytest.raises(ValueError, match="path must be a file, got the folder"):
        plot_pooled(res, tmp_path / "folder")
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="path: .* lies under .*which is a file"):
        plot_pooled(res, tmp_path / "file" / "x.png")
    with pytest.raises(TypeError, match="path must be a file path"):
        plot_pooled(res, 5)


def test_the_plot_of_many_seeds_has_a_capped_width_and_an_interrupted_one_leaves_nothing(runs, tmp_path, monkeypatch):
    from curio.experiments._pool import PLOT_LABELLED_SEEDS

    a, b = runs
    res = pooled_comparison([a, b], "active", "random_regions", resamples=100)
    many = {**res, "per_seed": [{**r, "seed": k} for k, r in enumerate(res["per_seed"] * 200)]}  # 600 seeds
    pixels = imread(plot_pooled(many, tmp_path / "many.png"))
    assert pixels.shape[1] == round((0.22 * PLOT_LABELLED_SEEDS + 2.0 + 2.6) * 110)
    import matplotlib.figure

    def interrupted(self, *args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", interrupted)
    with pytest.raises(KeyboardInterrupt):
        plot_pooled(res, tmp_path / "cut.png")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["many.png"]  # no temporary file left behind


def test_the_script_refuses_bad_flags_in_one_line_before_writing(runs, tmp_path):
    a, b = runs
    main = _pool_main()
    (tmp_path / "folder").mkdir()
    (tmp_path / "file").write_text("x")
    out = tmp_path / "pool.json"
    cases = [
        (["--out", str(tmp_path / "folder")], "--out must be a file, got the folder"),
        (["--figure", str(tmp_path / "folder")], "--figure must be a file, got the folder"),
        (["--out", str(tmp_path / "file" / "x.json")], "--out: .* lies under .*which is a file"),
        (["--out", str(out), "--figure", str(tmp_path / "folder")], "--figure must be a file"),
        (["--out", str(out), "--figure", str(out)], "--out and --figure must be different files"),
        (["--resamples", "1000000000000"], r"--resamples must be an int >= 1 and <= 10000000"),
        (["--reference", "x"], "--reference: method 'x' is not one of the methods"),
        (["--rival", "x"], "--rival: method 'x' is not one of the methods"),
        (["--rival", "active"], "--rival must differ from --reference"),
    ]
    for flags, match in cases:
        with pytest.raises(SystemExit, match="pool_seeds.py: error: " + match):
            main(["--runs", str(a), str(b), "--resamples", "50", *flags])
    for missing, match in ((tmp_path / "none", "does not exist"), (tmp_path / "folder", "holds no curiosity run")):
        with pytest.raises(SystemExit, match=f"pool_seeds.py: error: --runs: .*{match}"):
            main(["--runs", str(a), str(missing)])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "folder"]  # nothing written by a refused call


def test_ratios_beyond_the_axis_are_drawn_at_its_edge_and_counted(runs, tmp_path, monkeypatch):
    # a ratio of 1e300 overflowed matplotlib's log transform (a numpy warning) and squashed every other seed
    import warnings

    import matplotlib.figure

    from curio.experiments._pool import PLOT_RATIO_LIMIT

    a, b = runs
    res = pooled_comparison([a, b], "active", "random_regions", resamples=100)
    rows = [{**r} for r in res["per_seed"]]
    rows[0]["ratio"], rows[1]["ratio"] = 1e300, 1e-300
    drawn = []
    save = matplotlib.figure.Figure.savefig
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", lambda self, *a, **k: (drawn.append(self), save(self, *a, **k))[1])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        path = plot_pooled({**res, "per_seed": rows, "pooled": {**res["pooled"], "paired": {**res["pooled"]["paired"], "ratio": 1e300}}},
                           tmp_path / "wide.png")
    assert imread(path).ndim == 3
    ax = drawn[0].axes[0]
    lo, hi = ax.get_ylim()
    assert 1 / PLOT_RATIO_LIMIT / 1.06 <= lo < hi <= PLOT_RATIO_LIMIT * 1.06
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "2 seed(s) beyond 1e-06 or 1e+06, at the edge" in labels, labels
    assert "ratio of means 1e+300" in labels, labels  # the legend gives the true number
    edge = [pt for c in ax.collections for pt in c.get_offsets().tolist() if pt[0] in (0, 1)]
    assert sorted(y for _, y in edge) == [1 / PLOT_RATIO_LIMIT, PLOT_RATIO_LIMIT]
    # within the axis nothing moves: every other seed is drawn at its ratio
    inside = sorted(y for c in ax.collections for x, y in c.get_offsets().tolist() if x >= 2)
    assert inside == pytest.approx(sorted(r["ratio"] for r in rows[2:]))
