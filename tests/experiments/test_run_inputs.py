"""Bad inputs of the curiosity experiment are refused by name, before any work: its settings' bounds, a run's
config.json and the content of its loop results (whatever their digest says)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import curio
from curio._tensorfile import load_tensors, save_tensors
from curio.experiments import RUN_FORMAT, CuriosityConfig, load_config, load_loop_result, run_curiosity_experiment

_RESULT_KIND = "curio.curiosity_loop_result"


@pytest.mark.parametrize("field, value, message", [
    ("seeds", 10_001, r"seeds must be an int in \[1, 10000\]"),
    ("iterations", 10**6 + 1, r"iterations must be an int in \[1, 1000000\]"),
    ("d0_size", 10**6 + 1, r"d0_size must be an int in \[4, 1000000\]"),
    ("test_size", 10**6 + 1, r"test_size must be an int in \[1, 1000000\]"),
    ("curve_every", 10**6 + 1, r"curve_every must be an int in \[1, 1000000\]"),
    ("bootstrap_resamples", 10**7 + 1, r"bootstrap_resamples must be an int in \[1, 10000000\]"),
    ("n_candidates", 10**7 + 1, r"n_candidates must be an int in \[1, 10000000\]"),
    ("updates_per_push", 10**4 + 1, r"updates_per_push must be an int in \[1, 10000\]"),
    ("batch_size", 10**5 + 1, r"batch_size must be an int in \[1, 100000\]"),
    ("checkpoint_every", 10**6 + 1, r"checkpoint_every must be an int in \[1, 1000000\]"),
    ("offline_max_epochs", 10**6 + 1, r"offline_max_epochs must be an int in \[1, 1000000\]"),
    ("kappa", 10**6 + 1, r"kappa must be an int in \[2, 1000000\]"),
])
def test_sizes_have_upper_bounds_named_in_the_error(tmp_path, field, value, message):
    with pytest.raises(ValueError, match="CuriosityConfig." + message):
        CuriosityConfig(out=str(tmp_path), **{field: value})
    CuriosityConfig(out=str(tmp_path), **{field: value - 1 if field != "d0_size" else 4})  # the bound itself is fine


def test_a_hostile_config_json_goes_through_the_same_checks(tmp_path):
    stored = CuriosityConfig(out=str(tmp_path)).stored()
    stored["seeds"] = 10**9
    (tmp_path / "config.json").write_text(json.dumps({"format": RUN_FORMAT, "format_version": 2,
                                                      "curio_version": curio.__version__, "config": stored}))
    with pytest.raises(ValueError, match=r"config.json' holds a bad setting: CuriosityConfig.seeds must be an int in"):
        load_config(tmp_path)


def _tiny(out: Path, **kw) -> CuriosityConfig:
    return CuriosityConfig(out=str(out), seeds=1, d0_size=8, iterations=2, test_size=3, methods=("random",),
                           curve_every=1, budgets=(2,), bootstrap_resamples=10, kappa=3, n_candidates=5,
                           updates_per_push=1, batch_size=2, consolidate_epochs=0, offline_max_epochs=1,
                           checkpoint_every=1, workers=1, progress=False, **kw)


@pytest.mark.parametrize("kw, error, message", [
    ({"device": "meta"}, ValueError, "CuriosityConfig.device must be 'cpu', 'cuda' or 'cuda:N'"),
    ({"device": "cuda:99"}, ValueError, "CuriosityConfig.device"),
    ({"offline": "NOPE"}, FileNotFoundError, "CuriosityConfig.offline must be a curio world-model checkpoint"),
    ({"offline": "JUNK"}, ValueError, "CuriosityConfig.offline must be a curio world-model checkpoint"),
])
def test_the_device_and_the_offline_checkpoint_are_checked_before_anything_is_written(tmp_path, kw, error, message):
    (tmp_path / "junk.pt").write_bytes(b"\x80\x04not a checkpoint")
    kw = {k: {"NOPE": str(tmp_path / "nope.pt"), "JUNK": str(tmp_path / "junk.pt")}.get(v, v) for k, v in kw.items()}
    out = tmp_path / "run"
    with pytest.raises(error, match=message):
        run_curiosity_experiment(_tiny(out, **kw))
    assert not out.exists()


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("inputs") / "run"
    run_curiosity_experiment(_tiny(out))
    return out


def _poisoned(run: Path, tmp_path: Path, change) -> Path:
    """A copy of the run whose result.pt holds ``change``'d content, re-checksummed (its digest still the run's)."""
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(run, copy)
    path = copy / "seed_0" / "random" / "result.pt"
    state = load_tensors(path, kind=_RESULT_KIND)
    change(state)
    save_tensors(path, state, kind=_RESULT_KIND)
    return copy


def _set_sse(fn):
    def change(state):
        state["curve"]["heldout_sse"] = fn(state["curve"]["heldout_sse"])
    return change


def _set(key, value):
    def change(state):
        state[key] = value(state[key]) if callable(value) else value
    return change


def _push_nan(state):
    state["pushes"]["next", "polyflap_pose"][0, 3, 0] = float("nan")


def _push_missing(state):
    state["pushes"] = state["pushes"].exclude(("next", "effector_pose"))


def _junk_learner(state):
    state["learner"]["models"] = {"x": 1}


@pytest.mark.parametrize("change, message", [
    (_set_sse(lambda t: -t), "heldout_sse must be errors >= 0"),
    (_set_sse(lambda t: t > 0), "heldout_sse must be float64"),
    (_set_sse(lambda t: (t * 1000).long()), "heldout_sse must be float64"),
    (_set_sse(lambda t: t.half()), "heldout_sse must be float64"),
    (_set("history", 5), "history must be a list of dicts"),
    (_set("history", lambda h: h[:1]), "history must be one dict a push"),
    (_set("history", lambda h: [{**h[0], "position": 99}, *h[1:]]), r"history\[0\]"),
    (_push_nan, r"its entry \['pushes'\]\['next'\]\['polyflap_pose'\] holds NaN or inf"),
    (_push_missing, "pushes must be a TensorDict .* missing"),
    (_set("consolidation", {1: {"n": "x"}}), "consolidation must be a dict"),
    (_set("models_before_consolidation", {1: 5}), "models_before_consolidation must be"),
    (_set("consolidation_seconds", float("nan")), r"its entry \['consolidation_seconds'\] is nan"),
    (_junk_learner, "learner entry does not load"),
])
def test_a_result_with_a_valid_digest_but_bad_content_is_refused_by_entry(finished_run, tmp_path, change, message):
    load_loop_result(finished_run, "random", 0)  # the run's own file reads
    copy = _poisoned(finished_run, tmp_path, change)
    with pytest.raises(ValueError, match=r"result.pt' is corrupt: .*" + message):
        load_loop_result(copy, "random", 0)
