"""The scripts' command-line plumbing (``curio._cli``): help text as written, flags as typed."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pytest

from curio._cli import _brief, _parser, config_values, given_fields, parse_config, read_config_file

ROOT = Path(__file__).resolve().parents[1]


@dataclasses.dataclass
class _PercentConfig:
    """A config whose documentation holds a percent sign.

    Attributes:
        share: lowers the error by 15 % (and 100%% is not a format).
        n: how many, at least 1.
    """

    share: float = 0.5
    n: int = 1


def _squash(text: str) -> str:
    return " ".join(text.split())


def test_percent_in_a_field_doc_reaches_the_help_verbatim():
    text = _squash(_parser(_PercentConfig, None, suppress=False).format_help())
    assert "lowers the error by 15 % (and 100%% is not a format). (default: 0.5)" in text
    assert "option_strings" not in text


def test_parse_config_types_and_refuses(capsys):
    cfg = parse_config(_PercentConfig, ["--share", "0.25", "--n", "3"])
    assert cfg == _PercentConfig(share=0.25, n=3)
    capsys.readouterr()
    for argv, says in ((["--share", "nan"], "argument --share: must be a finite number, got 'nan'"),
                       (["--n", "1.5"], "argument --n: invalid int value: '1.5'")):
        with pytest.raises(SystemExit) as exit_:
            parse_config(_PercentConfig, argv)
        assert exit_.value.code == 2  # argparse's usage error
        assert says in capsys.readouterr().err


_EVERY_SCRIPT = r"""
import dataclasses, json, runpy, sys
from pathlib import Path
from curio._cli import _parser, field_docs
out = {}
for path in sorted(Path(sys.argv[1]).glob("*.py")):
    name = "curio_help_" + path.stem
    module = runpy.run_path(str(path), run_name=name)
    for obj in module.values():
        if dataclasses.is_dataclass(obj) and isinstance(obj, type) and obj.__module__ == name:
            out[f"{path.stem}.{obj.__qualname__}"] = {
                "help": _parser(obj, None, suppress=False).format_help(),
                "docs": field_docs(obj),
                "fields": [f.name for f in dataclasses.fields(obj)],
                "grouped": hasattr(obj, "GROUPS"), "hidden": list(getattr(obj, "HIDDEN", ())),
                "help_entries": dict(getattr(obj, "HELP", {})),
            }
print(json.dumps(out))
"""


def test_every_script_config_renders_each_field_doc_in_its_help():
    """Each script's ``--help`` shows every field's documentation as written (a subprocess: it imports them all)."""
    proc = subprocess.run([sys.executable, "-c", _EVERY_SCRIPT, str(ROOT / "scripts")], capture_output=True,
                          text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    configs = json.loads(proc.stdout.strip().splitlines()[-1])
    assert "curiosity_collect.CuriosityCollectConfig" in configs or any(k.startswith("curiosity_collect.")
                                                                        for k in configs)
    assert len(configs) >= 10
    for key, entry in configs.items():
        help_text = "".join(entry["help"].split())  # argparse wraps lines, also after hyphens
        assert "option_strings" not in help_text, key
        for field in entry["fields"]:
            doc = entry["docs"].get(field)
            assert doc, f"{key}: field {field!r} has no documentation"
            if entry["grouped"]:  # one short line a flag: its HELP entry or its doc's first sentence; rare ones named
                flag = "--" + field.replace("_", "-")
                short = entry["help_entries"].get(field) or _brief(doc)
                assert "".join(short.split()) in help_text or field in entry["hidden"], f"{key}: {flag}'s help"
                assert "".join(flag.split()) in help_text, f"{key}: {flag} is not named in --help"
            else:
                assert "".join(doc.split()) in help_text, f"{key}: --{field.replace('_', '-')}'s help is not its doc"


def _headless_env() -> dict[str, str]:
    import os

    return {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MUJOCO_GL")}


def test_every_script_picks_a_headless_renderer_before_it_imports_curio():
    """Without a display dm_control would try GLFW at import and print an X11 error: each script sets
    ``MUJOCO_GL=egl`` (only where it is unset and there is no display) before its first curio import."""
    import ast

    for path in sorted((ROOT / "scripts").glob("*.py")):
        body = ast.parse(path.read_text()).body
        first_curio = next((i for i, node in enumerate(body) if isinstance(node, (ast.Import, ast.ImportFrom)) and any(
            (getattr(node, "module", None) or alias.name).startswith("curio") for alias in node.names)), None)
        if first_curio is None:  # curio imported only inside a function: that function's process sets it (main)
            assert "MUJOCO_GL" in path.read_text(), path.name
            continue
        guard = [i for i, node in enumerate(body) if isinstance(node, ast.If) and "MUJOCO_GL" in ast.unparse(node.test)]
        assert guard and guard[0] < first_curio, path.name


def test_a_script_is_quiet_on_a_headless_machine():
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "replay_pushes.py"), "--help"], capture_output=True,
                          text=True, timeout=120, cwd=ROOT, env=_headless_env())
    assert proc.returncode == 0 and "--learner" in proc.stdout
    assert "GLFW" not in proc.stderr and "DISPLAY" not in proc.stderr, proc.stderr[-2000:]


@dataclasses.dataclass
class _GroupedConfig:
    """A config in groups.

    Attributes:
        n: how many. At least 1.
        names: which ones.
        rare: a rarely changed setting.
    """

    GROUPS = {"size": ("n", "rare"), "names": ("names",)}
    HIDDEN = ("rare",)
    n: int = 1
    names: tuple[str, ...] = ("a",)
    rare: float = 0.5


def test_a_config_file_in_sections_or_flat_and_the_flags_beside_it(tmp_path):
    (tmp_path / "c.toml").write_text('names = ["x", "y"]\n[size]\nn = 3\n')
    (tmp_path / "c.yaml").write_text("size:\n  n: 4\nrare: 0.25\n")
    (tmp_path / "c.json").write_text(json.dumps({"format": "some.run", "config": {"n": 5}}))  # a run folder's
    assert parse_config(_GroupedConfig, ["--config", str(tmp_path / "c.toml")]) == _GroupedConfig(3, ("x", "y"))
    assert parse_config(_GroupedConfig, ["--config", str(tmp_path / "c.toml"), "--n", "7"]) == _GroupedConfig(7, ("x", "y"))
    assert parse_config(_GroupedConfig, ["--config", str(tmp_path / "c.yaml")]) == _GroupedConfig(4, rare=0.25)
    assert parse_config(_GroupedConfig, ["--config", str(tmp_path / "c.json")]).n == 5
    assert config_values(_GroupedConfig, {"n": 2, "names": {"names": ["b"]}}) == {"n": 2, "names": ("b",)}  # a section
    assert given_fields(_GroupedConfig, ["--config", str(tmp_path / "c.toml"), "--rare", "1"]) == {"n", "names", "rare"}
    for data, says in (({"m": 1}, "'m' is not a setting"), ({"size": {"names": ["a"]}}, r"\[size\] 'names' is not a setting "
                       "of that section"), ({"size": 3}, "the section 'size' must be a table"),
                       ({"n": 1, "size": {"n": 2}}, "'n' is set twice")):
        with pytest.raises(ValueError, match=says):
            config_values(_GroupedConfig, data)
    (tmp_path / "bad.toml").write_text("n = = 1")
    with pytest.raises(ValueError, match="does not parse as TOML"):
        read_config_file(tmp_path / "bad.toml")
    (tmp_path / "list.yaml").write_text("- 1\n")
    with pytest.raises(ValueError, match="must hold a mapping of settings, got list"):
        read_config_file(tmp_path / "list.yaml")
    with pytest.raises(FileNotFoundError, match="no such file"):
        read_config_file(tmp_path / "none.toml")


def test_a_grouped_help_is_one_section_a_group_and_names_the_rare_settings():
    text = _parser(_GroupedConfig, None, suppress=False).format_help()
    assert "size:" in text and "names:" in text and "--names TEXT...  " in text and "which ones [a]" in text
    assert "how many [1]" in text and "--rare X" not in text and "Rarer settings (flags too): --rare." in _squash(text)
