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

def tf_header(path):
    raw = Path(path).read_bytes()
    return json.loads(raw[16:16 + int.from_bytes(raw[8:16], "little")])

def resave(path, edit):
    """Rewrite the tensor file at path with edit(obj) applied: a well-formed file of another content."""
    from curio._tensorfile import load_tensors, save_tensors
    kind = tf_header(path)["kind"]
    obj = load_tensors(path, kind=kind)
    edit(obj)
    save_tensors(path, obj, kind=kind)

def raw_tensorfile(path, tree, specs, data=b"", kind="k"):
    """A tensor file with this tree and these tensor descriptions, its checksum right (the later checks are reached)."""
    import hashlib as _h
    from curio._tensorfile import MAGIC, _digest
    header = {"format": "curio.tensors", "version": 1, "kind": kind, "byteorder": "little", "tensors": specs,
              "data_bytes": len(data), "sha256": _digest(kind, tree, specs, _h.sha256(data)), "tree": tree}
    raw = json.dumps(header).encode()
    Path(path).write_bytes(MAGIC + len(raw).to_bytes(8, "little") + raw + data)
    return Path(path)

def set_entry(ds, key, shape=None, dtype=None, data=None):
    """Give a dataset's entry another shape/dtype (and file contents), its checksum made to match."""
    f = ds / "data" / f"{key}.memmap"
    f.parent.mkdir(parents=True, exist_ok=True)
    if data is not None:
        f.write_bytes(data)
    digest = hashlib.sha256(f.read_bytes()).hexdigest()
    def edit(m):
        e = m["entries"].setdefault(key, {"dtype": "float32", "shape": [], "sha256": ""})
        e["sha256"] = digest
        if shape is not None: e["shape"] = shape
        if dtype is not None: e["dtype"] = dtype
    meta_edit(ds, edit)

def unwritable():
    """A folder path even root cannot create (sysfs refuses new folders; chmod does not stop root)."""
    p = Path("/sys/curio-audit-unwritable")
    try:
        p.mkdir()
    except PermissionError:
        return p
    p.rmdir()
    raise SystemExit("UNCLEAR no unwritable folder on this machine")

def peak_rss_mib():
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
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

# ------------------------------------------------------------------------------------ second look: new classes
TF = "tensor file"
ST = "states"
CASES += [
    # --- datasets: allocation bounded, every entry's shape and dtype
    C("t2.ds.sparse_file_claims_100k_pushes", """
        import tracemalloc
        from curio.envs import load_dataset
        ds = copy('ds'); n = 100_000
        def many(m):
            m['n'] = n; m['positions'] = (m['positions'] * n)[:n]; m['thetas_deg'] = (m['thetas_deg'] * n)[:n]
            m['outcomes'] = (m['outcomes'] * n)[:n]; m['outcome_rates'] = {k: m['outcomes'].count(k) / n for k in m['outcome_rates']}
            for e in m['entries'].values(): e['shape'][0] = n
        meta_edit(ds, many)
        for f in (ds / 'data').rglob('*.memmap'):
            os.truncate(f, f.stat().st_size // 4 * n)  # a hole of the claimed size: no disk blocks
        tracemalloc.start()
        try:
            load_dataset(ds)
        finally:
            peak = tracemalloc.get_traced_memory()[1] / 2**20
            assert peak < 16, f'the load allocated {peak:.0f} MiB for a sparse file before refusing it'
    """, "sparse", DS),
    C("t2.ds.action_width_1", """
        import numpy as np
        from curio.envs import load_dataset
        ds = copy('ds'); a = np.fromfile(ds / 'data' / 'action.memmap', dtype=np.float32).reshape(4, 91, 2)
        set_entry(ds, 'action', shape=[4, 91, 1], data=np.ascontiguousarray(a[..., :1]).tobytes())
        load_dataset(ds)
    """, "action", DS),
    C("t2.ds.action_width_0", """
        from curio.envs import load_dataset
        ds = copy('ds'); set_entry(ds, 'action', shape=[4, 91, 0], data=b'')
        load_dataset(ds)
    """, "action", DS),
    C("t2.ds.motor_command_width_6", """
        import numpy as np
        from curio.envs import load_dataset
        ds = copy('ds')
        for key in ('motor_command', 'next/motor_command'):
            a = np.fromfile(ds / 'data' / f'{key}.memmap', dtype=np.float32).reshape(4, 91, 7)
            set_entry(ds, key, shape=[4, 91, 6], data=np.ascontiguousarray(a[..., :6]).tobytes())
        load_dataset(ds)
    """, "motor_command", DS),
    C("t2.ds.done_stored_as_float", """
        import numpy as np
        from curio.envs import load_dataset
        ds = copy('ds'); d = np.fromfile(ds / 'data' / 'next' / 'done.memmap', dtype=np.bool_)
        set_entry(ds, 'next/done', dtype='float32', data=d.astype(np.float32).tobytes())
        load_dataset(ds)
    """, "done", DS),
    C("t2.ds.action_stored_as_int", """
        import numpy as np
        from curio.envs import load_dataset
        ds = copy('ds'); a = np.fromfile(ds / 'data' / 'action.memmap', dtype=np.float32)
        set_entry(ds, 'action', dtype='int32', data=a.astype(np.int32).tobytes())
        load_dataset(ds)
    """, "action", DS),
    C("t2.ds.entry_a_push_never_holds", """
        from curio.envs import load_dataset
        ds = copy('ds'); set_entry(ds, 'extra', shape=[4, 91, 1], data=b'\\0' * (4 * 91 * 4))
        load_dataset(ds)
    """, "extra", DS),
    C("t2.ds.reward_entry_missing", """
        from curio.envs import load_dataset
        ds = copy('ds'); (ds / 'data' / 'next' / 'reward.memmap').unlink()
        meta_edit(ds, lambda m: m['entries'].pop('next/reward'))
        load_dataset(ds)
    """, "reward", DS),
    C("t2.ds.metadata_repeats_a_key", """
        from curio.envs import load_dataset
        ds = copy('ds'); text = (ds / 'metadata.json').read_text()
        assert text.count('"seed": 0') == 1
        (ds / 'metadata.json').write_text(text.replace('"seed": 0', '"seed": 0, "seed": 7'))
        load_dataset(ds)
    """, "seed", DS),
    C("t2.ds.metadata_nan_theta", """
        from curio.envs import load_dataset
        ds = copy('ds'); text = (ds / 'metadata.json').read_text()
        m = json.loads(text); m['thetas_deg'][0] = float('nan'); (ds / 'metadata.json').write_text(json.dumps(m))
        load_dataset(ds)
    """, "thetas_deg", DS),
    C("t2.ds.unicode_folder_round_trip", """
        from curio.envs import collect_dataset, load_dataset
        out = WORK / 'poussées_ü_日本'
        d = collect_dataset(2, seed=3, out=out, num_workers=1, progress=False)
        assert (load_dataset(out) == d).all()
    """, None, DS),
    C("t2.ds.unicode_entry_key", """
        from curio.envs import load_dataset
        ds = copy('ds'); set_entry(ds, 'açtion', shape=[4, 91, 2], data=(ds / 'data' / 'action.memmap').read_bytes())
        load_dataset(ds)
    """, "açtion", DS),
    # --- tensor files: shapes, counts and nesting that name the file
    C("t2.tf.tree_nested_800_deep", """
        from curio._tensorfile import load_tensors
        node = 1
        for _ in range(800):  # JSON itself writes and reads this deep; the loader must refuse it by name
            node = [node]
        load_tensors(raw_tensorfile(WORK / 'deep.ct', node, []), kind='k')
    """, "deep.ct", TF),
    C("t2.tf.empty_tensor_of_absurd_shape", """
        from curio._tensorfile import load_tensors
        spec = [{'dtype': 'float32', 'shape': [0, 2**62, 2**62], 'offset': 0, 'nbytes': 0}]
        load_tensors(raw_tensorfile(WORK / 'shape.ct', {'__tensor__': 0}, spec), kind='k')
    """, "shape.ct", TF),
    C("t2.tf.tensor_of_40_dimensions", """
        from curio._tensorfile import load_tensors
        spec = [{'dtype': 'float32', 'shape': [0] * 40, 'offset': 0, 'nbytes': 0}]
        load_tensors(raw_tensorfile(WORK / 'dims.ct', {'__tensor__': 0}, spec), kind='k')
    """, "dims.ct", TF),
    C("t2.tf.tensordict_of_absurd_batch", """
        from curio._tensorfile import load_tensors
        tree = {'__tensordict__': {'batch_size': [0, 2**62, 2**62], 'names': None, 'items': {'__dict__': []}}}
        load_tensors(raw_tensorfile(WORK / 'td.ct', tree, []), kind='k')
    """, "td.ct", TF),
    C("t2.tf.dict_repeats_a_key", """
        from curio._tensorfile import load_tensors
        load_tensors(raw_tensorfile(WORK / 'dup.ct', {'__dict__': [['lr', 0.1], ['lr', 10.0]]}, []), kind='k')
    """, "dup.ct", TF),
    C("t2.tf.header_repeats_a_key", """
        from curio._tensorfile import load_tensors, MAGIC
        good = (FIX / 'wm.pt').read_bytes(); n = int.from_bytes(good[8:16], 'little')
        head = good[16:16 + n].replace(b'"kind":', b'"kind":"x","kind":', 1)
        p = WORK / 'hdup.pt'; p.write_bytes(MAGIC + len(head).to_bytes(8, 'little') + head + good[16 + n:])
        load_tensors(p, kind='curio.world_model')
    """, "hdup.pt", TF),
    C("t2.tf.bad_tensor_spec_fields", """
        from curio._tensorfile import load_tensors
        spec = [{'dtype': 'float32', 'shape': [2], 'offset': 0, 'nbytes': 8, 'extra': 1}]
        load_tensors(raw_tensorfile(WORK / 'spec.ct', {'__tensor__': 0}, spec, b'\\0' * 8), kind='k')
    """, "spec.ct", TF),
    # --- checkpoints and states: another configuration, non-finite values
    C("t2.ck.config_claims_a_huge_model", """
        from curio.world_models import load_checkpoint
        p = WORK / 'huge.pt'; shutil.copy(FIX / 'wm.pt', p)
        resave(p, lambda o: o['config'].update(hidden_size=4000))
        rss = peak_rss_mib()
        try:
            load_checkpoint(p)
        finally:
            grew = peak_rss_mib() - rss
            assert grew < 100, f'the load built a {grew:.0f} MiB model before refusing the weights'
    """, "huge.pt", CK),
    C("t2.ck.zero_normalisation_scale", """
        from curio.world_models import load_checkpoint
        p = WORK / 'scale.pt'; shutil.copy(FIX / 'wm.pt', p)
        resave(p, lambda o: o['state_dict']['features.polyflap_scale'].zero_())
        load_checkpoint(p)
    """, "scale", CK),
    C("t2.ck.weights_of_another_size", """
        from curio.world_models import load_checkpoint, LSTMWorldModel
        p = WORK / 'other.pt'; shutil.copy(FIX / 'wm.pt', p)
        resave(p, lambda o: o['state_dict'].update(LSTMWorldModel(hidden_size=12).state_dict()))
        load_checkpoint(p)
    """, "other.pt", CK),
    C("t2.st.reward_nan_statistics", """
        import torch
        from curio.intrinsic import PredictionErrorReward
        from curio.world_models import LSTMWorldModel
        t = PredictionErrorReward(LSTMWorldModel(), normalize=True)
        s = t.state_dict(); s['reward_var'] = torch.tensor(float('nan')); t.load_state_dict(s)
        assert not torch.isnan(t.reward_var), 'the NaN statistics loaded'
    """, "reward_var", ST),
    C("t2.st.reward_negative_count", """
        import torch
        from curio.intrinsic import PredictionErrorReward
        from curio.world_models import LSTMWorldModel
        t = PredictionErrorReward(LSTMWorldModel(), normalize=True)
        s = t.state_dict(); s['reward_count'] = torch.tensor(-3.0); t.load_state_dict(s)
    """, "reward_count", ST),
    C("t2.st.reward_state_of_other_units", """
        from curio.intrinsic import PredictionErrorReward
        from curio.world_models import LSTMWorldModel
        m = LSTMWorldModel()
        PredictionErrorReward(m, units='physical').load_state_dict(PredictionErrorReward(m).state_dict())
    """, "units", ST),
    C("t2.st.reward_transform_target_key_missing", """
        from torchrl.envs import TransformedEnv
        from curio.envs import make_push_env
        from curio.intrinsic import PredictionErrorReward
        from curio.world_models import LSTMWorldModel
        TransformedEnv(make_push_env(), PredictionErrorReward(LSTMWorldModel(), target_key='polyflap_posse',
                                                              units='physical'))
    """, "polyflap_posse", ST),
    C("t2.st.progress_reward_command_key_missing", """
        import torch
        from torchrl.envs import TransformedEnv
        from curio.envs import make_push_env
        from curio.intrinsic import IAC, LearningProgressReward
        iac = IAC(torch.zeros(1), torch.ones(1), kappa=4, tau=1, theta=2, seed=0)
        TransformedEnv(make_push_env(), LearningProgressReward(iac, command_key=('next', 'motor_comand')))
    """, "motor_comand", ST),
    C("t2.st.reward_add_to_a_missing_reward", """
        from torchrl.envs import TransformedEnv
        from curio.envs import make_push_env
        from curio.intrinsic import PredictionErrorReward
        from curio.world_models import LSTMWorldModel
        TransformedEnv(make_push_env(), PredictionErrorReward(LSTMWorldModel(), add_to_reward=True, env_reward_key='bonus'))
    """, "bonus", ST),
    C("t2.st.kernel_cache_others_can_write", """
        from curio.world_models import _native
        lib, manifest = _native._slot()
        if not lib.is_file():
            raise SystemExit('UNCLEAR no built kernel to copy')
        cache = WORK / 'kernels'; cache.mkdir(); shutil.copy(lib, cache / lib.name); shutil.copy(manifest, cache / manifest.name)
        os.chmod(cache, 0o777)
        code = "from curio.world_models import _native; ok, why = _native.kernel_status(); print('OK' if ok else 'REFUSED ' + why)"
        p = subprocess.run([PY, '-c', code], capture_output=True, text=True, timeout=120,
                           env={**os.environ, 'CURIO_KERNEL_CACHE': str(cache), 'PYTHONPATH': str(ROOT)})
        out = p.stdout.strip().splitlines()[-1] if p.stdout.strip() else p.stderr[-300:]
        assert not out.startswith('OK'), 'a kernel in a folder anyone can write was loaded and run'
        raise ValueError(out)
    """, "not trusted", ST),
    C("t2.st.json_written_with_nan", """
        from curio._io import atomic_write_json
        p = WORK / 'table1.json'; p.write_text('{"good": 1}')
        try:
            atomic_write_json(p, {'active': {'avg_sse': float('nan')}})
        finally:
            assert json.loads(p.read_text(), parse_constant=lambda c: (_ for _ in ()).throw(AssertionError(f'{c} written'))) == {'good': 1}, 'the old file was lost'
    """, "table1.json", ST),
    # --- run folders: links, non-finite results, unwritable outputs
    C("t2.run.loop_folder_is_a_link_on_resume", """
        cp = copy('run'); (cp / 'table1.json').unlink()
        outside = WORK / 'outside'; shutil.copytree(cp / 'seed_0' / 'random', outside); (outside / 'result.pt').unlink()
        shutil.rmtree(cp / 'seed_0' / 'random'); (cp / 'seed_0' / 'random').symlink_to(outside)
        before = tree_hash(outside)
        p = script('curiosity_collect.py', '--resume', cp, '--no-progress')
        assert tree_hash(outside) == before, 'the resume wrote through the link into ' + str(outside)
        expect_script_error(p, 'symlink')
    """, "symlink", RUN),
    C("t2.run.heldout_is_a_link", """
        cp = copy('run'); (cp / 'table1.json').unlink()
        shutil.move(str(cp / 'heldout'), str(WORK / 'heldout_elsewhere')); (cp / 'heldout').symlink_to(WORK / 'heldout_elsewhere')
        expect_script_error(script('curiosity_collect.py', '--resume', cp, '--no-progress'), 'heldout')
    """, "heldout", RUN),
    C("t2.run.load_loop_result_through_a_link", """
        from curio.experiments import load_loop_result
        cp = copy('run'); other = WORK / 'other'; shutil.copytree(cp / 'seed_0' / 'active', other)
        shutil.rmtree(cp / 'seed_0' / 'active'); (cp / 'seed_0' / 'active').symlink_to(other)
        load_loop_result(cp, 'active', 0)
    """, "symlink", RUN),
    C("t2.run.nan_in_a_stored_model_resumed", """
        import torch
        cp = copy('run'); (cp / 'table1.json').unlink()
        def poison_learner(o):
            def walk(x):
                if isinstance(x, torch.Tensor) and x.is_floating_point() and x.numel() > 20:
                    x.view(-1)[0] = float('nan'); return True
                if isinstance(x, dict):
                    return any(walk(v) for v in x.values())
                if isinstance(x, (list, tuple)):
                    return any(walk(v) for v in x)
                return False
            assert walk(o['learner']), 'no weights in the learner state'
        resave(cp / 'seed_0' / 'active' / 'result.pt', poison_learner)
        p = script('curiosity_collect.py', '--resume', cp, '--no-progress')
        t1 = cp / 'table1.json'
        if t1.exists():
            json.loads(t1.read_text(), parse_constant=lambda c: (_ for _ in ()).throw(AssertionError(f'table1.json holds {c}')))
        expect_script_error(p, 'result.pt')
    """, "result.pt", RUN),
    C("t2.run.nan_in_models_before_consolidation_resumed", """
        cp = copy('run'); (cp / 'table1.json').unlink()
        def poison(o):
            for sd in o['models_before_consolidation'].values():
                sd['lstm.weight_ih'].view(-1)[0] = float('nan')
        resave(cp / 'seed_0' / 'random' / 'result.pt', poison)
        p = script('curiosity_collect.py', '--resume', cp, '--no-progress')
        t1 = cp / 'table1.json'
        if t1.exists():
            json.loads(t1.read_text(), parse_constant=lambda c: (_ for _ in ()).throw(AssertionError(f'table1.json holds {c}')))
        expect_script_error(p, 'result.pt')
    """, "result.pt", RUN),
    C("t2.run.config_repeats_a_key", """
        cp = copy('run'); (cp / 'table1.json').unlink(); text = (cp / 'config.json').read_text()
        assert text.count('"iterations": 6') == 1
        (cp / 'config.json').write_text(text.replace('"iterations": 6', '"iterations": 6, "iterations": 60'))
        expect_script_error(script('curiosity_collect.py', '--resume', cp, '--no-progress'), 'config.json')
    """, "config.json", RUN),
    C("t2.run.table1_is_strict_json", """
        text = (FIX / 'run' / 'table1.json').read_text()
        json.loads(text, parse_constant=lambda c: (_ for _ in ()).throw(AssertionError(f'table1.json holds {c}')))
    """, None, RUN),
    C("t2.cli.collect_unwritable_out", "expect_script_error(script('collect_dataset.py', '--n', '1', '--workers', '1', '--no-progress', '--no-render', '--out', unwritable() / 'ds'), 'curio-audit-unwritable')", "curio-audit-unwritable", CLI),
    C("t2.cli.curiosity_unwritable_out", "expect_script_error(script('curiosity_collect.py', '--seeds', '1', '--d0-size', '4', '--iterations', '2', '--test-size', '2', '--workers', '1', '--no-progress', '--out', unwritable() / 'run'), 'curio-audit-unwritable')", "curio-audit-unwritable", CLI),
    C("t2.cli.train_unwritable_out", "expect_script_error(script('train_world_model.py', '--sizes', '10', '--folds', '2', '--synthetic', '--no-progress', '--no-figures', '--max-epochs', '1', '--out', unwritable() / 'w'), 'curio-audit-unwritable')", "curio-audit-unwritable", CLI),
    C("t2.cli.collect_full_disk_keeps_the_old_dataset", """
        from curio.envs import load_dataset
        out = copy('ds'); before = tree_hash(out)
        code = "\\n".join(["import resource, runpy, signal, sys", "signal.signal(signal.SIGXFSZ, signal.SIG_IGN)",
                           "resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))",
                           f"sys.argv = ['collect_dataset.py', '--n', '3', '--seed', '1', '--workers', '1', '--no-progress', '--no-render', '--overwrite', '--out', {str(out)!r}]",
                           f"runpy.run_path({str(ROOT / 'scripts' / 'collect_dataset.py')!r}, run_name='__main__')"])
        p = subprocess.run([PY, '-c', code], capture_output=True, text=True, timeout=300,
                           env={**os.environ, 'PYTHONPATH': str(ROOT), 'PYTHONDONTWRITEBYTECODE': '1'}, cwd=WORK)
        assert tree_hash(out) == before, 'the failed overwrite changed the old dataset'
        assert not [q.name for q in WORK.iterdir() if q.name.startswith('.ds')], 'a temporary folder was left'
        expect_script_error(p, 'too large')
    """, "too large", CLI),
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
p = None if os.environ.get("AUDIT_NO_RUN") else subprocess.run([sys.executable, os.path.join(os.environ["AUDIT_ROOT"], "scripts", "curiosity_collect.py"), "--out", str(FIX / "run"),
                    "--seeds", "1", "--d0-size", "12", "--iterations", "6", "--test-size", "6", "--offline-max-epochs", "3",
                    "--kappa", "3", "--n-candidates", "50", "--checkpoint-every", "2", "--consolidate-epochs", "4",
                    "--workers", "1", "--no-progress"], env=env, capture_output=True, text=True)
assert p is None or p.returncode == 0, p.stderr[-2000:]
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
    cases = [c for c in CASES if cfg.only is None or any(o in c["id"] for o in cfg.only.split(","))]
    needs_run = any("'run'" in c["code"] for c in cases)  # the tiny curiosity run is the slowest fixture
    subprocess.run([sys.executable, "-c", FIXTURES], env={**env, **({} if needs_run else {"AUDIT_NO_RUN": "1"})}, check=True)
    print(f"fixtures built with {root} in {time.perf_counter() - t0:.0f} s")
    (tmp / "prelude.py").write_text(PRELUDE)
    (tmp / "runner.py").write_text(RUNNER)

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
