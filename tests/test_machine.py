"""The machine a run was made on (curio._machine): described, and recorded in its folder."""

from __future__ import annotations

import json
import logging
from importlib import metadata

import torch

from curio._machine import _ISA, _NUMERIC_ENV, MACHINE_FILE, machine_info, record_machine
from curio.experiments import CuriosityConfig, run_curiosity_experiment
from curio.world_models import available_backends


def test_the_description_names_the_cpu_its_vector_extensions_and_the_libraries(monkeypatch):
    for name in _NUMERIC_ENV:  # a thread count (or any other of them) set by the caller must not show up below
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("ATEN_CPU_CAPABILITY", "avx2")
    info = machine_info()
    assert isinstance(info["cpu"], str) and info["cpu"]
    assert set(info["isa"]) <= set(_ISA) and info["isa"] == [f for f in _ISA if f in info["isa"]]  # in _ISA's order
    assert info["torch_cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert info["packages"]["torch"] == metadata.version("torch") and info["packages"]["mujoco"] == metadata.version("mujoco")
    assert info["environment"] == {"ATEN_CPU_CAPABILITY": "avx2"}  # a variable that changes numbers, as set
    kernel = info["native_kernel"]
    assert kernel["available"] == (available_backends()["native"] == "available")
    if kernel["available"]:
        assert kernel["lanes"] in (8, 16) and "-O3" in kernel["flags"]
    else:
        assert kernel["lanes"] == 0 and kernel["reason"]
    json.dumps(info)  # JSON-ready


def test_a_fresh_start_replaces_the_list_and_a_resume_appends(tmp_path, caplog):
    path = record_machine(tmp_path, resumed=False)
    assert path == tmp_path / MACHINE_FILE
    assert [r["resumed"] for r in json.loads(path.read_text())] == [False]
    record_machine(tmp_path, resumed=True)
    first, second = json.loads(path.read_text())
    assert (first["resumed"], second["resumed"]) == (False, True) and first["cpu"] == second["cpu"]
    assert first["started"] <= second["started"] and second["started"].endswith("+00:00")
    record_machine(tmp_path, resumed=False)  # a fresh run in the folder: its own list
    assert len(json.loads(path.read_text())) == 1
    for bad in ("{not json", '{"a": 1}', "[1, 2]"):  # corrupt or foreign: logged and replaced, never a stop
        path.write_text(bad)
        with caplog.at_level(logging.WARNING, logger="curio._machine"):
            record_machine(tmp_path, resumed=True)
        assert [r["resumed"] for r in json.loads(path.read_text())] == [True]
        assert str(path) in caplog.text
        caplog.clear()
    assert sorted(p.name for p in tmp_path.iterdir()) == [MACHINE_FILE]  # nothing half-written left beside it


def test_a_hostile_machine_file_never_stops_the_run(tmp_path, caplog):
    import pytest

    path = tmp_path / MACHINE_FILE
    hostile = {
        "nested too deep": lambda: path.write_text("[" * 100_000 + "]" * 100_000),
        "too large": lambda: path.write_text("[" + ",".join(["{}"] * 1_500_000) + "]"),
        "a link to a device": lambda: path.symlink_to("/dev/zero"),
        "NaN in a record": lambda: path.write_text('[{"a": NaN}]'),
    }
    for what, make in hostile.items():
        make()
        with caplog.at_level(logging.WARNING, logger="curio._machine"):
            assert record_machine(tmp_path, resumed=True) == path, what
        records = json.loads(path.read_text(), parse_constant=lambda c: pytest.fail(f"{what}: {c} written"))
        assert not path.is_symlink() and records[-1]["resumed"] is True, what
        assert len(records) == (2 if what == "NaN in a record" else 1), what  # a valid list is kept, made strict JSON
        path.unlink()
    victim = tmp_path / "victim.json"  # a link to a list elsewhere: read, and the link (not its target) replaced
    victim.write_text("[]")
    path.symlink_to(victim)
    record_machine(tmp_path, resumed=True)
    assert victim.read_text() == "[]" and not path.is_symlink()
    path.unlink()
    path.mkdir()  # a folder in its place: logged, not written, the run goes on
    with caplog.at_level(logging.WARNING, logger="curio._machine"):
        assert record_machine(tmp_path, resumed=True) is None
    assert path.is_dir() and "is a folder" in caplog.text
    with pytest.raises(ValueError, match="resumed must be a bool, got 'no'"):
        record_machine(tmp_path, resumed="no")


def test_a_curiosity_run_records_its_machine_and_each_resume(tmp_path):
    cfg = CuriosityConfig(out=str(tmp_path / "run"), seeds=1, d0_size=8, test_size=4, iterations=2, offline_max_epochs=1,
                          workers=1, kappa=3, n_candidates=10, updates_per_push=1, batch_size=2, consolidate_epochs=0,
                          curve_every=2, budgets=(2,), bootstrap_resamples=50, methods=("random",), progress=False)
    run_curiosity_experiment(cfg)
    run_curiosity_experiment(cfg, resume=True)
    records = json.loads((tmp_path / "run" / MACHINE_FILE).read_text())
    assert [r["resumed"] for r in records] == [False, True]
    assert records[0]["packages"]["torch"] == metadata.version("torch")
