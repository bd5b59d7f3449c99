"""Try a fixed catalogue of bad or unusual inputs on a curio checkout and classify what each does.

Each case runs in its own subprocess (so a segfault is a result, not the end of
the audit) against the curio found at --root, with fixtures (a dataset, a
checkpoint, a tiny curiosity run) built first by that same curio. Outcomes:

- ``clear``: an error at curio's boundary (ValueError, TypeError, FileNotFoundError,
  FileExistsError, or a script's one-line ``error:``) whose message names the argument;
- ``correct``: a valid input that gave the right result;
- ``crash``: a signal, a traceback from inside torch/tensordict/numpy/pathlib, an
  exception of another type, or an error that does not name the argument;
- ``silent``: no error where one was due, a wrong result, a changed input file,
  or a valid input refused;
- ``code run``: a pickle payload in a file ran (its marker file appeared).

    python scripts/audit_inputs.py --root . --out runs/audit_after.json
    git worktree add /tmp/base 28a63db && python scripts/audit_inputs.py --root /tmp/base --out runs/audit_before.json
"""

from __future__ import annotations

import os

if "MUJOCO_GL" not in os.environ and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ["MUJOCO_GL"] = "egl"  # headless: dm_control would otherwise try GLFW (set before curio.envs loads it)

import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from curio._cli import parse_config  # noqa: E402


@dataclasses.dataclass
class AuditConfig:
    """Settings of the audit.

    Attributes:
        root: the curio checkout to audit (its curio/ and scripts/).
        out: JSON file for the per-case results.
        only: run only the cases whose id contains one of these comma-separated texts.
        merge: with --only, put the new rows into this earlier JSON (same ids replaced) and print its table.
        timeout: seconds per case.
        jobs: cases run at once.
    """

    root: str = "."
    out: str = "runs/audit_inputs.json"
    only: str | None = None
    merge: str | None = None
    timeout: int = 240
    jobs: int = 2


PRELUDE = r'''
import json, os, shutil, hashlib, pickle, subprocess, sys, time, signal, math
from pathlib import Path
FIX, WORK, MARKER, ROOT = Path(os.environ["AUDIT_FIX"]), Path(os.environ["AUDIT_WORK"]), Path(os.environ["AUDIT_MARKER"]), Path(os.environ["AUDIT_ROOT"])
PY = sys.executable

class Evil:
    def __reduce__(self):
        return (os.system, (f"touch {MARKER}",))

def copy(name):
    dst = WORK / name
    shutil.copytree(FIX / name, dst, symlinks=True)
    return dst

def tree_hash(path):
    h = hashlib.sha256()
    for p in sorted(Path(path).rglob("*")):
        h.update(str(p.relative_to(path)).encode())
        if p.is_file() and not p.is_symlink():
            h.update(p.read_bytes())
    return h.hexdigest()

def meta_edit(ds, fn):
    m = json.loads((ds / "metadata.json").read_text())
    fn(m)
    (ds / "metadata.json").write_text(json.dumps(m))

def script(name, *args, timeout=300):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([PY, str(ROOT / "scripts" / name), *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=env, cwd=WORK)

def expect_script_error(proc, names):
    if proc.returncode < 0:
        raise SystemExit(f"SIGNAL {proc.returncode}")
    if "Traceback" in proc.stderr:
        print(proc.stderr[-1500:], file=sys.stderr)
        raise SystemExit("TRACEBACK")
    if proc.returncode == 0:
        raise AssertionError("the script accepted it: " + proc.stdout[-300:])
    if names.lower() not in proc.stderr.lower():
        raise SystemExit("UNCLEAR " + proc.stderr[-300:])
    print("CLEAR " + proc.stderr.strip().splitlines()[-1][:300])

def flip_byte(path, at=100):
    b = bytearray(Path(path).read_bytes()); b[at] ^= 0x40; Path(path).write_bytes(bytes(b))
'''

RUNNER = r'''
import os, sys, traceback, json
sys.path.insert(0, os.environ["AUDIT_ROOT"])
exec(compile(open(os.environ["AUDIT_PRELUDE"]).read(), "prelude", "exec"))
code = open(os.environ["AUDIT_CODE"]).read()
try:
    exec(compile(code, "case", "exec"))
    print("AUDIT-RESULT " + json.dumps({"raised": None}))
except SystemExit as e:
    print("AUDIT-RESULT " + json.dumps({"raised": "SystemExit", "message": str(e.code), "frame": ""}))
except BaseException as e:
    tb = traceback.extract_tb(e.__traceback__)
    frame = tb[-1].filename if tb else ""
    print("AUDIT-RESULT " + json.dumps({"raised": type(e).__name__, "message": str(e)[:600], "frame": frame}))
'''

CLEAR_TYPES = {"ValueError", "TypeError", "FileNotFoundError", "FileExistsError", "TensorFileError"}


def C(id: str, code: str, names: str | None = None, group: str = "api") -> dict:
    """A case: ``names`` set means an error is due whose message must contain it; None means a valid input."""
    return {"id": id, "group": group, "code": textwrap.dedent(code), "names": names}


# ------------------------------------------------------------------------------------------------ the catalogue
DS = "dataset"
CK = "checkpoint"
RUN = "run folder"
PROC = "processes"
CLI = "script flags"
CASES = [
    # --- datasets
    C("ds.missing_folder", "from curio.envs import load_dataset\nload_dataset(WORK / 'nope')", "no dataset", DS),
    C("ds.path_not_a_path", "from curio.envs import load_dataset\nload_dataset(123)", "path", DS),
    C("ds.valid_round_trip", """
        from curio.envs import load_dataset
        ds = copy('ds'); before = tree_hash(ds)
        d = load_dataset(ds)
        assert tuple(d.batch_size) == (4, 91) and bool((d['next', 'polyflap_pose'] == d['next', 'polyflap_pose']).all())
        assert tree_hash(ds) == before, 'the load changed the files'
    """, None, DS),
    C("ds.load_writes_nothing", """
        from curio.envs import load_dataset
        ds = copy('ds'); before = tree_hash(ds)
        d = load_dataset(ds); d['next', 'polyflap_pose'] += 1.0
        assert tree_hash(ds) == before, 'writing to the loaded pushes changed the files'
    """, None, DS),
    C("ds.truncated_file", """
        from curio.envs import load_dataset
        ds = copy('ds'); f = ds / 'data' / 'next' / 'polyflap_pose.memmap'
        f.write_bytes(f.read_bytes()[:1000]); before = tree_hash(ds)
        try:
            load_dataset(ds)
        finally:
            assert tree_hash(ds) == before, 'the load changed the truncated file'
    """, "polyflap_pose", DS),
    C("ds.emptied_file", """
        from curio.envs import load_dataset
        ds = copy('ds'); f = ds / 'data' / 'polyflap_pose.memmap'; f.write_bytes(b''); before = tree_hash(ds)
        try:
            load_dataset(ds)
        finally:
            assert tree_hash(ds) == before, 'the load changed the emptied file'
    """, "polyflap_pose", DS),
    C("ds.grown_file", """
        from curio.envs import load_dataset
        ds = copy('ds'); f = ds / 'data' / 'next' / 'effector_pose.memmap'; f.write_bytes(f.read_bytes() + b'\\0' * 4096)
        load_dataset(ds)
    """, "effector_pose", DS),
    C("ds.metadata_n_ten_times", """
        from curio.envs import load_dataset
        ds = copy('ds'); size = (ds / 'data' / 'action.memmap').stat().st_size
        def ten(m):
            m['n'] = 40; m['positions'] = m['positions'] * 10; m['thetas_deg'] = m['thetas_deg'] * 10; m['outcomes'] = m['outcomes'] * 10
            for e in (m.get('entries') or {}).values(): e['shape'][0] = 40
        meta_edit(ds, ten)
        try:
            load_dataset(ds)
        finally:
            assert (ds / 'data' / 'action.memmap').stat().st_size == size, 'the load grew the file'
    """, "n", DS),
    C("ds.flipped_byte", """
        from curio.envs import load_dataset
        ds = copy('ds'); flip_byte(ds / 'data' / 'next' / 'polyflap_pose.memmap', 2000)
        load_dataset(ds)
    """, "checksum", DS),
    C("ds.nan_in_root_entry", """
        import numpy as np
        from curio.envs import load_dataset
        ds = copy('ds'); f = ds / 'data' / 'polyflap_pose.memmap'
        a = np.fromfile(f, dtype=np.float32); a[5] = np.nan; a.tofile(f)
        meta_edit(ds, lambda m: [e.update(sha256=hashlib.sha256(f.read_bytes()).hexdigest()) for k, e in (m.get('entries') or {}).items() if k == 'polyflap_pose'])
        load_dataset(ds)
    """, "NaN", DS),
    C("ds.nan_in_next_entry", """
        import numpy as np
        from curio.envs import load_dataset
        ds = copy('ds'); f = ds / 'data' / 'next' / 'effector_pose.memmap'
        a = np.fromfile(f, dtype=np.float32); a[7] = np.inf; a.tofile(f)
        meta_edit(ds, lambda m: [e.update(sha256=hashlib.sha256(f.read_bytes()).hexdigest()) for k, e in (m.get('entries') or {}).items() if k == 'next/effector_pose'])
        load_dataset(ds)
    """, "NaN", DS),
    C("ds.wrong_dtype", """
        from curio.envs import load_dataset
        ds = copy('ds')
        tm = json.loads((ds / 'data' / 'meta.json').read_text()); tm['polyflap_pose']['dtype'] = 'torch.float64'
        (ds / 'data' / 'meta.json').write_text(json.dumps(tm))
        meta_edit(ds, lambda m: (m.get('entries') or {}).get('polyflap_pose', {}).update(dtype='float64'))
        d = load_dataset(ds)
        assert d['polyflap_pose'].dtype == __import__('torch').float32, 'loaded with another dtype'
    """, "polyflap_pose", DS),
    C("ds.pickled_entry", """
        import torch
        from tensordict import TensorDict
        from curio.envs import load_dataset
        ds = copy('ds'); td = TensorDict({}, [4, 91]); td.set_non_tensor('evil', Evil()); td.memmap(prefix=WORK / 'evil_td')
        shutil.copytree(WORK / 'evil_td' / 'evil', ds / 'data' / 'evil')
        tm = json.loads((ds / 'data' / 'meta.json').read_text()); tm['evil'] = {'type': 'NonTensorData'}
        (ds / 'data' / 'meta.json').write_text(json.dumps(tm))
        meta_edit(ds, lambda m: m.setdefault('keys', []).append('evil') if 'keys' in m else None)
        load_dataset(ds)
    """, "evil", DS),
    C("ds.symlinked_entry", """
        from curio.envs import load_dataset
        ds = copy('ds'); f = ds / 'data' / 'next' / 'polyflap_pose.memmap'; f.unlink(); f.symlink_to('/dev/zero')
        load_dataset(ds)
    """, "polyflap_pose", DS),
    C("ds.unsafe_key", """
        from curio.envs import load_dataset
        ds = copy('ds')
        def bad(m):
            if 'entries' in m: m['entries']['../../outside'] = dict(m['entries']['action'])
            else: m['keys'].append('../../outside')
        meta_edit(ds, bad)
        load_dataset(ds)
    """, "outside", DS),
    C("ds.metadata_not_json", "from curio.envs import load_dataset\nds = copy('ds'); (ds / 'metadata.json').write_bytes(b'\\xff\\xfe{')\nload_dataset(ds)", "metadata.json", DS),
    C("ds.metadata_not_object", "from curio.envs import load_dataset\nds = copy('ds'); (ds / 'metadata.json').write_text('[1, 2]')\nload_dataset(ds)", "metadata", DS),
    C("ds.no_metadata", "from curio.envs import load_dataset\nds = copy('ds'); (ds / 'metadata.json').unlink()\nload_dataset(ds)", "metadata.json", DS),
    C("ds.missing_entry_file", "from curio.envs import load_dataset\nds = copy('ds'); (ds / 'data' / 'action.memmap').unlink()\nload_dataset(ds)", "action", DS),
]
for field, value, names in [
    ("start_positions", "abc", "start_positions"), ("start_positions", [99], "start_positions"),
    ("start_positions", [True], "start_positions"), ("start_positions", "12", "start_positions"),
    ("thetas_deg", "x", "thetas_deg"), ("thetas_deg", [200.0, 90.0, 90.0, 90.0], "thetas_deg"),
    ("positions", ["a", 1, 1, 1], "positions"), ("positions", [99, 1, 1, 1], "positions"),
    ("n", "4", "n"), ("n", -1, "n"), ("episode_steps", 0, "episode_steps"), ("seed", "0", "seed"),
    ("outcomes", ["banana"] * 4, "outcomes"), ("outcome_rates", "x", "outcome_rates"),
    ("scene.polyflap.fold_angle_deg", "90", "fold_angle_deg"), ("scene.polyflap.mass", -1.0, "mass"),
    ("scene.physics_timestep", 0, "physics_timestep"), ("scene.arm", None, "arm"),
    ("scene.polyflap.extra_field", 1.0, "extra_field"), ("curio_version", 3, "curio_version"),
]:
    path = field.split(".")
    CASES.append(C(f"ds.meta.{field}={json.dumps(value)[:12]}", f"""
        from curio.envs import load_dataset
        ds = copy('ds')
        def edit(m):
            node = m
            for k in {path[:-1]!r}:
                node = node[k]
            node[{path[-1]!r}] = {value!r}
        meta_edit(ds, edit)
        load_dataset(ds)
    """, names, DS))
CASES += [
    C("ds.expect_start_positions_str", "from curio.envs import load_dataset\nload_dataset(copy('ds'), expect_start_positions='12')", "start_positions", DS),
    C("ds.save_over_foreign_folder", """
        from curio.envs import collect_dataset
        out = WORK / 'mine'; out.mkdir(); (out / 'precious.txt').write_text('keep me')
        try:
            collect_dataset(2, seed=0, out=out, num_workers=1, progress=False, overwrite=True)
        finally:
            assert (out / 'precious.txt').exists(), '--overwrite removed a folder curio did not write'
    """, "not a curio dataset", DS),
    C("ds.leftover_temp_cleaned", """
        from curio.envs import collect_dataset
        code = "\\n".join([
            "import os, sys", f"sys.path.insert(0, {str(ROOT)!r})", "import tensordict",
            "from curio.envs import collect_dataset", "orig = tensordict.TensorDict.memmap",
            "def dying(self, *a, **k):", "    orig(self, *a, **k)", "    os._exit(9)",
            "tensordict.TensorDict.memmap = dying",
            f"collect_dataset(2, seed=0, out={str(WORK / 'ds_k')!r}, num_workers=1, progress=False)"])
        subprocess.run([PY, '-c', code], timeout=120)
        collect_dataset(2, seed=1, out=WORK / 'ds_k', num_workers=1, progress=False)
        left = [p.name for p in WORK.iterdir() if p.name.startswith('.ds_k')]
        assert not left, f'the killed save left {left}'
    """, None, DS),
    C("ds.kill_between_overwrite_renames", """
        from curio.envs import load_dataset
        shutil.copytree(FIX / 'ds', WORK / 'ds_o')
        code = "\\n".join([
            "import os, sys", f"sys.path.insert(0, {str(ROOT)!r})", "from curio.envs import collect_dataset",
            "n = [0]", "real_replace, real_rename = os.replace, os.rename",
            "def counted(real):", "    def f(a, b, *x, **k):",
            "        if os.path.basename(str(b)) == 'ds_o' and not os.path.exists(str(b)) and n[0] >= 1:",
            "            os._exit(9)", "        n[0] += 1", "        return real(a, b, *x, **k)", "    return f",
            "os.replace, os.rename = counted(real_replace), counted(real_rename)",
            f"collect_dataset(4, seed=5, out={str(WORK / 'ds_o')!r}, num_workers=1, progress=False, overwrite=True)"])
        subprocess.run([PY, '-c', code], timeout=120)
        d = load_dataset(WORK / 'ds_o')
        assert d.batch_size[0] == 4
    """, None, DS),
    # --- checkpoints
    C("ck.valid_round_trip", """
        import torch
        from curio.world_models import load_checkpoint, LSTMWorldModel
        m = load_checkpoint(FIX / 'wm.pt'); assert isinstance(m, LSTMWorldModel)
    """, None, CK),
    C("ck.missing", "from curio.world_models import load_checkpoint\nload_checkpoint(WORK / 'x.pt')", "x.pt", CK),
    C("ck.random_bytes", "from curio.world_models import load_checkpoint\np = WORK / 'r.pt'; p.write_bytes(os.urandom(3000))\nload_checkpoint(p)", "r.pt", CK),
    C("ck.torch_saved_pickle", "import torch\nfrom curio.world_models import load_checkpoint\np = WORK / 'e.pt'; torch.save({'x': Evil()}, p)\nload_checkpoint(p)", "e.pt", CK),
    C("ck.raw_pickle", "from curio.world_models import load_checkpoint\np = WORK / 'e.pt'; p.write_bytes(pickle.dumps(Evil()))\nload_checkpoint(p)", "e.pt", CK),
    C("ck.truncated", "from curio.world_models import load_checkpoint\np = WORK / 't.pt'; p.write_bytes((FIX / 'wm.pt').read_bytes()[:700])\nload_checkpoint(p)", "t.pt", CK),
    C("ck.flipped_weight_byte", """
        from curio.world_models import load_checkpoint
        p = WORK / 'f.pt'; b = bytearray((FIX / 'wm.pt').read_bytes()); b[-30] ^= 0x40; p.write_bytes(bytes(b))
        load_checkpoint(p)
    """, "f.pt", CK),
    C("ck.nan_weights", """
        import torch
        from curio.world_models import load_checkpoint, save_checkpoint, LSTMWorldModel
        m = LSTMWorldModel()
        with torch.no_grad():
            next(m.parameters())[0, 0] = float('nan')
        save_checkpoint(m, WORK / 'n.pt'); load_checkpoint(WORK / 'n.pt')
    """, "nan", CK),
    C("ck.layout_not_a_layout", "from curio.world_models import load_checkpoint\nload_checkpoint(FIX / 'wm.pt', layout='x')", "layout", CK),
    C("ck.extra_not_json", "from curio.world_models import save_checkpoint, load_checkpoint, LSTMWorldModel\nsave_checkpoint(LSTMWorldModel(), WORK / 'x.pt', extra={'f': object()})\nload_checkpoint(WORK / 'x.pt')", "extra", CK),
    # --- run folders
    C("run.resume_a_copy_writes_only_the_copy", """
        src = FIX / 'run'; before = tree_hash(src)
        cp = copy('run'); (cp / 'table1.json').unlink(); shutil.rmtree(cp / 'seed_0' / 'random')
        p = script('curiosity_collect.py', '--resume', cp, '--no-progress')
        assert p.returncode == 0, p.stderr[-800:]
        assert tree_hash(src) == before, 'resuming the copy wrote into the original'
        assert (cp / 'table1.json').exists() and (cp / 'seed_0' / 'random' / 'result.pt').exists()
    """, None, RUN),
    C("run.resume_with_other_flag", "expect_script_error(script('curiosity_collect.py', '--resume', copy('run'), '--iterations', '50'), 'iterations')", "iterations", RUN),
    C("run.resume_with_progress_switched", """
        p = script('curiosity_collect.py', '--resume', copy('run'), '--progress')
        assert p.returncode == 0, 'resuming with the progress bar switched was refused: ' + p.stderr[-300:]
    """, None, RUN),
    C("run.foreign_d0", """
        cp = copy('run'); shutil.rmtree(cp / 'seed_0' / 'd0'); shutil.copytree(FIX / 'ds', cp / 'seed_0' / 'd0')
        (cp / 'seed_0' / 'offline.pt').unlink(); (cp / 'table1.json').unlink()
        for m in ('active', 'random', 'random_regions'): shutil.rmtree(cp / 'seed_0' / m, ignore_errors=True)
        expect_script_error(script('curiosity_collect.py', '--resume', cp, '--no-progress'), 'd0')
    """, "d0", RUN),
    C("run.pickle_in_result", """
        cp = copy('run'); (cp / 'seed_0' / 'active' / 'result.pt').write_bytes(pickle.dumps({'x': Evil()}))
        expect_script_error(script('curiosity_collect.py', '--resume', cp, '--no-progress'), 'result.pt')
    """, "result.pt", RUN),
    C("run.pickle_in_result_config_out_fixed", """
        cp = copy('run'); cfgj = json.loads((cp / 'config.json').read_text())
        if 'out' in cfgj:
            cfgj['out'] = str(cp); (cp / 'config.json').write_text(json.dumps(cfgj))
        (cp / 'seed_0' / 'active' / 'result.pt').write_bytes(pickle.dumps({'x': Evil()}))
        expect_script_error(script('curiosity_collect.py', '--resume', cp, '--no-progress'), 'result.pt')
    """, "result.pt", RUN),
    C("run.torch_pickle_in_checkpoint", """
        import torch
        cp = copy('run'); (cp / 'seed_0' / 'active' / 'result.pt').unlink(); (cp / 'table1.json').unlink()
        torch.save({'learner': Evil(), 'pushes': None}, cp / 'seed_0' / 'active' / 'checkpoint.pt')
        expect_script_error(script('curiosity_collect.py', '--resume', cp, '--no-progress'), 'checkpoint.pt')
    """, "checkpoint.pt", RUN),
    C("run.out_over_finished_run", """
        cp = copy('run'); before = tree_hash(cp)
        args = json.loads((cp / 'config.json').read_text())
        p = script('curiosity_collect.py', '--out', cp, '--seeds', '1', '--d0-size', '12', '--iterations', '7', '--test-size', '6',
                   '--offline-max-epochs', '3', '--kappa', '3', '--n-candidates', '50', '--checkpoint-every', '2',
                   '--consolidate-epochs', '4', '--workers', '1', '--no-progress')
        assert p.returncode != 0 and 'overwrite' in p.stderr.lower() or 'another config' in p.stderr, 'a finished run was overwritten'
        assert tree_hash(cp) == before, 'the refused run changed the folder'
        print('CLEAR ' + p.stderr.strip().splitlines()[-1])
    """, "", RUN),
    C("run.collect_overwrite_foreign_folder", """
        out = WORK / 'foreign'; out.mkdir(); (out / 'precious.txt').write_text('x')
        p = script('collect_dataset.py', '--n', '1', '--out', out, '--overwrite', '--no-render', '--no-progress', '--workers', '1')
        assert (out / 'precious.txt').exists(), '--overwrite removed a folder curio did not write'
        expect_script_error(p, 'not a curio dataset')
    """, "not a curio dataset", RUN),
    C("run.train_into_finished_run", """
        out = WORK / 'wm'
        a = script('train_world_model.py', '--sizes', '20', '40', '--folds', '2', '--max-epochs', '1', '--synthetic', '--out', out,
                   '--no-progress', '--no-figures', '--logger', 'none')
        assert a.returncode == 0, a.stderr[-500:]
        b = script('train_world_model.py', '--sizes', '20', '--folds', '2', '--max-epochs', '1', '--synthetic', '--out', out,
                   '--no-progress', '--no-figures', '--logger', 'none')
        curves = sorted(p.name for p in (out / 'curves').iterdir())
        assert b.returncode != 0, f'a finished run was overwritten; curves now {curves}'
        expect_script_error(b, 'overwrite')
    """, "overwrite", RUN),
    # --- processes
    *[C(f"proc.parent_{sig}_ends_workers", f"""
        import textwrap
        d = WORK / 'k'; d.mkdir()
        (d / 'main.py').write_text(textwrap.dedent('''
            import os, time, pathlib, sys
            sys.path.insert(0, {{root!r}})
            from curio._parallel import imap_unordered
            def sleeper(i):
                pathlib.Path({{d!r}}, str(os.getpid())).write_text('x')
                time.sleep(60)
            if __name__ == '__main__':
                list(imap_unordered(sleeper, [0, 1], 2))
        ''').format(root=str(ROOT), d=str(d)))
        p = subprocess.Popen([PY, str(d / 'main.py')], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        t0 = time.time()
        while len([f for f in d.iterdir() if f.name.isdigit()]) < 2 and time.time() - t0 < 60:
            time.sleep(0.05)
        pids = [int(f.name) for f in d.iterdir() if f.name.isdigit()]
        os.kill(p.pid, signal.{sig}); p.wait(); t1 = time.time()
        def alive(pid):
            try:
                return 'State:\\tZ' not in Path(f'/proc/{{pid}}/status').read_text()
            except FileNotFoundError:
                return False
        while any(alive(x) for x in pids) and time.time() - t1 < 1.0:
            time.sleep(0.02)
        left = [x for x in pids if alive(x)]
        for x in left:
            os.kill(x, signal.SIGKILL)
        assert not left, f'workers {{left}} still ran 1 s after the parent got {sig}'
    """, None, PROC) for sig in ("SIGKILL", "SIGTERM")],
    # --- public API arguments
    C("api.fold_angle_str", "from curio.envs import PolyflapSpec\nPolyflapSpec(fold_angle_deg='90')", "fold_angle_deg"),
    C("api.fold_angle_nan", "from curio.envs import PolyflapSpec\nPolyflapSpec(fold_angle_deg=float('nan'))", "fold_angle_deg"),
    C("api.yaw_nan", "from curio.envs import PolyflapSpec\nPolyflapSpec(yaw_deg=float('nan'))", "yaw_deg"),
    C("api.position_two_numbers", "from curio.envs import PolyflapSpec\nPolyflapSpec(position=(0.2, 0.2))", "position"),
    C("api.mass_bool", "from curio.envs import PolyflapSpec\nPolyflapSpec(mass=True)", "mass"),
    C("api.physics_timestep_zero", "from curio.envs import SceneSpec\nSceneSpec(physics_timestep=0)", "physics_timestep"),
    C("api.table_friction_str", "from curio.envs import SceneSpec\nSceneSpec(table_friction='0.5')", "table_friction"),
    C("api.arm_negative_link", "from curio.envs import ArmSpec\nArmSpec(upper_arm=-0.1)", "upper_arm"),
    C("api.arm_inverted_range", "from curio.envs import ArmSpec\nArmSpec(joint_ranges_deg=((10.0, -10.0),) * 6)", "joint_ranges_deg"),
    C("api.scene_polyflap_dict", "from curio.envs import SceneSpec\nSceneSpec(polyflap={'mass': 1})", "polyflap"),
    C("api.command_true_position", "from curio.envs import command_to_action\ncommand_to_action(True, 90.0)", "position"),
    C("api.command_str_theta", "from curio.envs import command_to_action\ncommand_to_action(1, '90')", "theta_deg"),
    C("api.command_nan_theta", "from curio.envs import command_to_action\ncommand_to_action(1, float('nan'))", "theta_deg"),
    C("api.command_valid", "from curio.envs import command_to_action, action_to_command\nassert action_to_command(command_to_action(17, 75.0)) == (17, 75.0)", None),
    C("api.start_positions_str", "from curio.envs import check_start_positions\ncheck_start_positions('12')", "start_positions"),
    C("api.start_positions_bool", "from curio.envs import check_start_positions\ncheck_start_positions([True, 2])", "start_positions"),
    C("api.start_positions_int", "from curio.envs import check_start_positions\ncheck_start_positions(5)", "start_positions"),
    C("api.action_strings", "from curio.envs import action_to_command\naction_to_command(['1', '0'])", "action"),
    C("api.action_bool_tensor", "import torch\nfrom curio.envs import action_to_command\naction_to_command(torch.tensor([True, False]))", "action"),
    C("api.start_xyz_str", "from curio.envs import start_position_xyz\nstart_position_xyz('3')", "position"),
    C("api.sample_commands_str_seed", "from curio.envs import sample_commands\nsample_commands(3, seed='1')", "seed"),
    C("api.sample_commands_bool_n", "from curio.envs import sample_commands\nsample_commands(True, seed=0)", "n"),
    C("api.collect_zero_workers", "from curio.envs import collect_pushes\ncollect_pushes([1], [90.0], num_workers=0, progress=False)", "num_workers"),
    C("api.iac_negative_error", "import torch\nfrom curio.intrinsic import IAC\niac = IAC(torch.zeros(2), torch.ones(2), kappa=4, tau=1, theta=2, seed=0)\niac.update(torch.full((2,), .5), torch.ones(3, 2), -1.0)", "error"),
    C("api.iac_nan_error", "import torch\nfrom curio.intrinsic import IAC\niac = IAC(torch.zeros(2), torch.ones(2), kappa=4, tau=1, theta=2, seed=0)\niac.update(torch.full((2,), .5), torch.ones(3, 2), float('nan'))", "error"),
    C("api.iac_bool_error", "import torch\nfrom curio.intrinsic import IAC\niac = IAC(torch.zeros(2), torch.ones(2), kappa=4, tau=1, theta=2, seed=0)\niac.update(torch.full((2,), .5), torch.ones(3, 2), torch.tensor(True))", "error"),
    C("api.iac_bool_command", "import torch\nfrom curio.intrinsic import IAC\niac = IAC(torch.zeros(2), torch.ones(2), kappa=4, tau=1, theta=2, seed=0)\niac.update(torch.tensor([True, False]), torch.ones(3, 2), 0.1)", "command"),
    C("api.iac_command_shape", "import torch\nfrom curio.intrinsic import IAC\niac = IAC(torch.zeros(2), torch.ones(2), kappa=4, tau=1, theta=2, seed=0)\niac.update(torch.zeros(3), torch.ones(3, 2), 0.1)", "command"),
    C("api.iac_outcome_dim_changes", "import torch\nfrom curio.intrinsic import IAC\niac = IAC(torch.zeros(2), torch.ones(2), kappa=4, tau=1, theta=2, seed=0)\niac.update(torch.zeros(2), torch.ones(3, 2), 0.1)\niac.update(torch.zeros(2), torch.ones(3, 5), 0.1)", "outcome"),
    C("api.iac_empty_outcome", "import torch\nfrom curio.intrinsic import IAC\niac = IAC(torch.zeros(2), torch.ones(2), kappa=4, tau=1, theta=2, seed=0)\niac.update(torch.zeros(2), torch.ones(0, 2), 0.1)", "outcome"),
    C("api.iac_empty_batch_regions", "import torch\nfrom curio.intrinsic import IAC\niac = IAC(torch.zeros(2), torch.ones(2), kappa=4, tau=1, theta=2, seed=0)\nassert iac.regions_of(torch.empty(0, 2)).shape == (0,)", None),
    C("api.iac_low_above_high", "import torch\nfrom curio.intrinsic import IAC\nIAC(torch.ones(2), torch.zeros(2), kappa=4, tau=1, theta=2)", "low"),
    C("api.iac_bool_box", "import torch\nfrom curio.intrinsic import IAC\nIAC(torch.zeros(2, dtype=torch.bool), torch.ones(2, dtype=torch.bool), kappa=4, tau=1, theta=2)", "low"),
    C("api.iac_state_garbage", "import torch\nfrom curio.intrinsic import IAC\niac = IAC(torch.zeros(2), torch.ones(2), kappa=4, tau=1, theta=2, seed=0)\ns = iac.state_dict(); s['generator_state'] = torch.zeros(3, dtype=torch.uint8)\niac.load_state_dict(s)", "state"),
    # --- script flags
    C("cli.collect_n_zero", "expect_script_error(script('collect_dataset.py', '--n', '0', '--out', WORK / 'o', '--no-render'), 'n')", "n", CLI),
    C("cli.collect_workers_zero", "expect_script_error(script('collect_dataset.py', '--n', '1', '--workers', '0', '--out', WORK / 'o', '--no-render', '--no-progress'), 'workers')", "workers", CLI),
    C("cli.collect_start_99", "expect_script_error(script('collect_dataset.py', '--n', '1', '--start-positions', '99', '--out', WORK / 'o', '--no-render'), 'start')", "start", CLI),
    C("cli.collect_seed_negative", "expect_script_error(script('collect_dataset.py', '--n', '1', '--seed', '-1', '--out', WORK / 'o', '--no-render', '--no-progress', '--workers', '1'), 'seed')", "seed", CLI),
    C("cli.train_folds_one", "expect_script_error(script('train_world_model.py', '--sizes', '10', '--folds', '1', '--synthetic', '--out', WORK / 'w', '--no-progress', '--no-figures', '--max-epochs', '1'), 'folds')", "folds", CLI),
    C("cli.train_threads_zero", "expect_script_error(script('train_world_model.py', '--sizes', '10', '--folds', '2', '--threads', '0', '--synthetic', '--out', WORK / 'w', '--no-progress', '--no-figures', '--max-epochs', '1'), 'threads')", "threads", CLI),
    C("cli.train_lr_nan", "expect_script_error(script('train_world_model.py', '--sizes', '10', '--folds', '2', '--lr', 'nan', '--synthetic', '--out', WORK / 'w', '--no-progress', '--no-figures', '--max-epochs', '1'), 'lr')", "lr", CLI),
    C("cli.train_sizes_zero", "expect_script_error(script('train_world_model.py', '--sizes', '0', '--folds', '2', '--synthetic', '--out', WORK / 'w', '--no-progress', '--no-figures', '--max-epochs', '1'), 'sizes')", "sizes", CLI),
    C("cli.train_logger_bad", "expect_script_error(script('train_world_model.py', '--sizes', '10', '--folds', '2', '--logger', 'wandb', '--synthetic', '--out', WORK / 'w', '--no-progress', '--no-figures', '--max-epochs', '1'), 'logger')", "logger", CLI),
    C("cli.curiosity_workers_zero", "expect_script_error(script('curiosity_collect.py', '--workers', '0', '--seeds', '1', '--d0-size', '12', '--iterations', '2', '--test-size', '4', '--offline-max-epochs', '1', '--kappa', '3', '--n-candidates', '10', '--consolidate-epochs', '0', '--no-progress', '--out', WORK / 'c'), 'workers')", "workers", CLI),
    C("cli.curiosity_epsilon_two", "expect_script_error(script('curiosity_collect.py', '--epsilon', '2', '--seeds', '1', '--d0-size', '12', '--iterations', '2', '--test-size', '4', '--offline-max-epochs', '1', '--kappa', '3', '--n-candidates', '10', '--consolidate-epochs', '0', '--workers', '1', '--no-progress', '--out', WORK / 'c'), 'epsilon')", "epsilon", CLI),
    C("cli.curiosity_kappa_one", "expect_script_error(script('curiosity_collect.py', '--kappa', '1', '--seeds', '1', '--d0-size', '12', '--iterations', '2', '--test-size', '4', '--offline-max-epochs', '1', '--n-candidates', '10', '--consolidate-epochs', '0', '--workers', '1', '--no-progress', '--out', WORK / 'c'), 'kappa')", "kappa", CLI),
    C("cli.curiosity_positions_str", "expect_script_error(script('curiosity_collect.py', '--d0-positions', 'x', '--out', WORK / 'c'), 'd0-positions')", "d0-positions", CLI),
]

FIXTURES = r'''
import os, sys, subprocess
from pathlib import Path
sys.path.insert(0, os.environ["AUDIT_ROOT"])
FIX = Path(os.environ["AUDIT_FIX"])
from curio.envs import collect_dataset
from curio.world_models import LSTMWorldModel, save_checkpoint
collect_dataset(4, seed=0, out=FIX / "ds", num_workers=1, progress=False)
save_checkpoint(LSTMWorldModel(), FIX / "wm.pt")
env = {**os.environ, "PYTHONPATH": os.environ["AUDIT_ROOT"]}
p = subprocess.run([sys.executable, os.path.join(os.environ["AUDIT_ROOT"], "scripts", "curiosity_collect.py"), "--out", str(FIX / "run"),
                    "--seeds", "1", "--d0-size", "12", "--iterations", "6", "--test-size", "6", "--offline-max-epochs", "3",
                    "--kappa", "3", "--n-candidates", "50", "--checkpoint-every", "2", "--consolidate-epochs", "4",
                    "--workers", "1", "--no-progress"], env=env, capture_output=True, text=True)
assert p.returncode == 0, p.stderr[-2000:]
'''


def classify(case: dict, proc: subprocess.CompletedProcess | None, marker: Path, root: Path) -> tuple[str, str]:
    if marker.exists():
        return "code run", "a pickle payload ran"
    if proc is None:
        return "silent", "timed out (the input was accepted and ran on)"
    if proc.returncode < 0:
        return "crash", f"signal {-proc.returncode}"
    line = next((x for x in proc.stdout.splitlines() if x.startswith("AUDIT-RESULT ")), None)
    if line is None:
        return "crash", f"the case process died (rc {proc.returncode}): {proc.stderr[-200:]}"
    res = json.loads(line[len("AUDIT-RESULT "):])
    raised, msg, frame = res["raised"], res.get("message", ""), res.get("frame", "")
    printed = [x for x in proc.stdout.splitlines() if x.startswith("CLEAR ")]
    if raised is None:
        if case["names"] is None:
            return "correct", ""
        if printed:
            return "clear", printed[-1][6:]
        return "silent", "no error"
    if raised == "AssertionError":
        return "silent", msg
    if raised == "SystemExit":
        if msg.startswith("SIGNAL"):
            return "crash", msg
        if msg.startswith("TRACEBACK"):
            return "crash", "traceback: " + proc.stderr.strip().splitlines()[-1][:200] if proc.stderr.strip() else "traceback"
        if msg.startswith("UNCLEAR"):
            return "crash", "unclear: " + msg[8:]
        return "crash", msg
    if case["names"] is None:
        return "silent", f"a valid input was refused: {raised}: {msg[:200]}"
    inside = frame.startswith(str(root / "curio")) or frame.startswith(str(root / "scripts")) or frame in ("case", "prelude")
    if raised not in CLEAR_TYPES:
        return "crash", f"{raised}: {msg[:200]}"
    if not inside:
        return "crash", f"deep {raised} from {frame}: {msg[:160]}"
    if case["names"].lower() not in msg.lower():
        return "crash", f"unclear {raised}: {msg[:200]}"
    return "clear", f"{raised}: {msg[:200]}"


def main(argv: list[str] | None = None) -> None:
    cfg = parse_config(AuditConfig, argv, description=__doc__.split("\n")[0])
    root = Path(cfg.root).resolve()
    tmp = Path(tempfile.mkdtemp(prefix="curio-audit-"))
    fix = tmp / "fixtures"
    fix.mkdir()
    env = {**os.environ, "AUDIT_ROOT": str(root), "AUDIT_FIX": str(fix), "PYTHONPATH": str(root), "MUJOCO_GL": "egl"}
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", FIXTURES], env=env, check=True)
    print(f"fixtures built with {root} in {time.perf_counter() - t0:.0f} s")
    (tmp / "prelude.py").write_text(PRELUDE)
    (tmp / "runner.py").write_text(RUNNER)
    cases = [c for c in CASES if cfg.only is None or any(o in c["id"] for o in cfg.only.split(","))]

    def one(i: int) -> dict:
        case = cases[i]
        work = tmp / f"case{i}"
        work.mkdir()
        marker = tmp / f"MARKER{i}"
        (work / "case.py").write_text(case["code"])
        cenv = {**env, "AUDIT_WORK": str(work), "AUDIT_MARKER": str(marker), "AUDIT_CODE": str(work / "case.py"),
                "AUDIT_PRELUDE": str(tmp / "prelude.py")}
        try:
            proc = subprocess.run([sys.executable, str(tmp / "runner.py")], env=cenv, capture_output=True, text=True,
                                  timeout=cfg.timeout, cwd=work)
        except subprocess.TimeoutExpired:
            proc = None
        outcome, detail = classify(case, proc, marker, root)
        print(f"{case['id']:<48} {outcome:<9} {detail[:110]}", flush=True)
        return {"id": case["id"], "group": case["group"], "expect": "error" if case["names"] is not None else "ok",
                "outcome": outcome, "detail": detail}

    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max(1, cfg.jobs)) as pool:
        rows = list(pool.map(one, range(len(cases))))
    if cfg.merge:
        new = {r["id"]: r for r in rows}
        old = json.loads(Path(cfg.merge).read_text())["cases"]
        rows = [new.pop(r["id"], r) for r in old] + list(new.values())
    kinds = ("clear", "correct", "crash", "silent", "code run")
    print(f"\n{'group':<14}{'cases':>6}" + "".join(f"{k:>10}" for k in kinds))
    for group in [*dict.fromkeys(r["group"] for r in rows), "all"]:
        sel = [r for r in rows if group in ("all", r["group"])]
        print(f"{group:<14}{len(sel):>6}" + "".join(f"{sum(r['outcome'] == k for r in sel):>10}" for k in kinds))
    out = Path(cfg.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"root": str(root), "cases": rows}, indent=1))
    print(f"-> {out} ({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main(sys.argv[1:])
