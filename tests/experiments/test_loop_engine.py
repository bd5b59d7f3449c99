"""run_curiosity_experiment's engine arguments and curiosity_collect.py's --ray are checked before any work."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from curio.experiments import CuriosityConfig, run_curiosity_experiment

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("kwargs, match", [
    ({"engine": "spark"}, "engine must be None, 'local', 'ray' or a curio.Engine, got 'spark'"),
    ({"ray_address": "127.0.0.1:6379"}, "ray_address must be a non-empty 'HOST:PORT' with engine='ray'"),
    ({"engine": "local", "ray_address": "127.0.0.1:6379"}, "with engine='local'"),
    ({"engine": "ray", "ray_address": ""}, "ray_address must be a non-empty"),
])
def test_bad_engine_arguments_are_named_before_the_run_folder_is_made(tmp_path, kwargs, match):
    with pytest.raises(ValueError, match=match):
        run_curiosity_experiment(CuriosityConfig(out=str(tmp_path / "run"), progress=False), **kwargs)
    assert not (tmp_path / "run").exists()


@pytest.fixture(scope="module")
def collect_main():
    spec = importlib.util.spec_from_file_location("curiosity_collect_script", REPO / "scripts" / "curiosity_collect.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("value", ["not an address", "host", "http://x:1", "1.2.3.4:port"])
def test_curiosity_collect_refuses_a_malformed_ray_address(collect_main, tmp_path, value):
    with pytest.raises(SystemExit) as e:
        collect_main.main(["--out", str(tmp_path / "run"), "--ray", value])
    assert "--ray must be 'local' (start a local Ray), 'auto', 'HOST:PORT'" in str(e.value.code)
    assert not (tmp_path / "run").exists()


def test_ray_is_accepted_with_resume_and_maps_to_the_engine(collect_main, tmp_path):
    with pytest.raises(SystemExit) as e:  # not "cannot be given with --resume": only the missing run is reported
        collect_main.main(["--resume", str(tmp_path / "none"), "--ray", "127.0.0.1:6379"])
    assert "config.json missing" in str(e.value.code)
    assert collect_main.engine_of(None) == {}
    assert collect_main.engine_of("local") == {"engine": "ray", "ray_address": None}
    assert collect_main.engine_of("10.0.0.1:6379") == {"engine": "ray", "ray_address": "10.0.0.1:6379"}
    cli = collect_main.parse_config(collect_main.CuriosityCollectConfig, ["--ray"])
    assert cli.ray == "local"
