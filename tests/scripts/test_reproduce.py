"""scripts/reproduce.py: what each target runs and writes, named as the docs name the artefacts."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "reproduce.py"


def _dry_run(target: str, out: Path, *flags: str) -> dict:
    done = subprocess.run([sys.executable, str(SCRIPT), target, "--out", str(out), "--dry-run", *flags],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


@pytest.fixture(scope="module")
def plan_all(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("artefacts") / "out"
    return _dry_run("all", out), out


def test_a_dry_run_lists_the_steps_and_the_files_and_writes_nothing(plan_all: tuple[dict, Path]) -> None:
    plan, out = plan_all
    assert plan["target"] == "all" and plan["out"] == str(out.resolve())
    assert not out.exists()  # nothing run, nothing written
    assert plan["minutes_on_2_cores"] == 68
    names = [s["name"] for s in plan["steps"]]
    assert names[0] == "push" and "Table 1, Figs. 5-9" in names and names[-1] == "distractor: the variant against uniform choice"
    assert len(plan["files"]) == len(set(plan["files"])) == 30
    # every file under a folder named by what it shows
    assert {f.split("/")[0] for f in plan["files"]} == {"push", "world_model", "paper", "distractor", "variant"}


def test_the_files_are_the_ones_the_docs_show(plan_all: tuple[dict, Path]) -> None:
    plan, _ = plan_all
    files = set(plan["files"])
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    shown = set(re.findall(r"docs/artefacts/([\w/.-]+\.(?:png|gif))", readme))
    assert shown and shown <= files  # every figure the README shows is re-created
    linked = set(re.findall(r"\]\(artefacts/((?:push|world_model|paper|distractor|variant)/[\w.-]+)\)",
                            (ROOT / "docs" / "results.md").read_text(encoding="utf-8")))
    made = {f for f in linked if f in files}
    assert {"paper/statistics.json", "distractor/statistics.json", "variant/vs_uniform.json", "variant/learning_curves.png",
            "distractor/oracle_vs_uniform.json", "push/forecast_flip.gif", "world_model/fig4_sse_vs_size.png"} <= made


def test_each_command_runs_a_script_of_the_repository_with_flags_it_accepts(plan_all: tuple[dict, Path], script_main, capsys) -> None:
    plan, out = plan_all
    commands = [s["command"] for s in plan["steps"] if isinstance(s["command"], list)]
    assert len(commands) == 7
    helps: dict[str, str] = {}
    for command in commands:
        script = Path(command[1])
        assert script.parent == ROOT / "scripts" and script.is_file()
        if script.stem not in helps:
            with pytest.raises(SystemExit):
                script_main(script.stem)(["--help"])
            helps[script.stem] = capsys.readouterr().out
        for flag in (a for a in command[2:] if a.startswith("--")):
            assert re.search(rf"(^|\s){re.escape(flag)}\b", helps[script.stem]), (script.stem, flag)
        assert str(out.resolve()) in " ".join(command)  # every run folder and output lies under OUT
    rivals = next(c for c in commands if "riac" in c)  # the docs' four-method comparison, with their settings
    assert rivals[rivals.index("--methods") + 1:] == ["active", "riac", "error_max", "random_regions", "--seeds", "10"]
    variant = next(c for c in commands if "active_own_spread_esplit_floor" in c and "curiosity_collect.py" in c[1])
    assert variant[variant.index("--kappa"):] == ["--kappa", "50", "--hidden-size", "40", "--consolidate-epochs", "0", "--seeds", "10"]


def test_seeds_change_every_curiosity_run_and_only_those(tmp_path: Path) -> None:
    plan = _dry_run("paper", tmp_path / "out", "--seeds", "2")
    collect = [s["command"] for s in plan["steps"] if "curiosity_collect.py" in s["command"][1]]
    assert collect and all(c[c.index("--seeds") + 1] == "2" for c in collect)
    assert all("--seeds" not in s["command"] for s in plan["steps"] if "train_world_model.py" in s["command"][1])


@pytest.mark.parametrize(
    ("argv", "message"),
    [(["everything"], "invalid choice: 'everything'"), (["paper", "--seeds", "0"], "--seeds must be >= 1, got 0"), ([], "target")],
)
def test_a_bad_target_or_seed_count_is_refused_by_name(tmp_path: Path, argv: list[str], message: str) -> None:
    done = subprocess.run([sys.executable, str(SCRIPT), *argv, "--out", str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert done.returncode == 2 and message in done.stderr and "Traceback" not in done.stderr
    assert not (tmp_path / "out").exists()


def test_the_help_states_each_targets_time_on_2_cores() -> None:
    done = subprocess.run([sys.executable, str(SCRIPT), "--help"], capture_output=True, text=True, timeout=120, cwd=ROOT)
    text = " ".join(done.stdout.split())
    assert done.returncode == 0
    assert "push about 3 min, paper about 15 min, distractor about 50 min, all about 68 min" in text


def test_run_copies_what_each_step_writes_and_resumes_a_run_folder_it_finds(tmp_path: Path, monkeypatch) -> None:
    """The plumbing of ``run``: each step's program runs, its files land under OUT by their names, and a run
    folder that holds a config.json is continued with ``--resume`` (here a six-line program stands in for a
    script, to keep the test short; the scripts' own runs are tested beside them)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("_reproduce", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules["_reproduce"] = module
    spec.loader.exec_module(module)
    out, run = tmp_path / "out", tmp_path / "out" / "runs" / "r"
    program = tmp_path / "a_script.py"
    program.write_text("import json, pathlib, sys\nargs = sys.argv[1:]\n"
                       "d = pathlib.Path(args[args.index('--resume') + 1] if '--resume' in args else args[args.index('--out') + 1])\n"
                       "d.mkdir(parents=True, exist_ok=True)\n(d / 'config.json').write_text('{}')\n"
                       "(d / 'table.json').write_text(json.dumps(args))\n")
    step = module.Step("a run", (sys.executable, str(program), "--out", str(run), "--seeds", "3"), str(run),
                       (("table.json", "topic/table.json"),))
    monkeypatch.setattr(module, "steps", lambda target, out_, seeds: [step])
    assert module.run("paper", out, 3) == [out / "topic" / "table.json"]
    assert json.loads((out / "topic" / "table.json").read_text()) == ["--out", str(run), "--seeds", "3"]
    module.run("paper", out, 3)  # again: the folder exists, so the run continues with its own settings
    assert json.loads((out / "topic" / "table.json").read_text()) == ["--resume", str(run)]
