"""Bad input, threads, forks and the build of the native kernel: each case in a subprocess, so a crash fails the test."""

from __future__ import annotations

import os
import subprocess
import textwrap

import pytest

from _snippets import REFUSES, run_python

from curio.world_models._native import kernel_status

needs_kernel = pytest.mark.skipif(not kernel_status()[0], reason=f"the native kernel is unavailable: {kernel_status()[1]}")

PRELUDE = """
import os, sys, threading, time
import torch
from curio.world_models import LSTMWorldModel, PeepholeLSTM, set_kernel_threads
from curio.world_models import _native
""" + REFUSES


def _run(code: str, env: dict | None = None, timeout: int = 240) -> str:
    """Runs ``code`` after :data:`PRELUDE` in a fresh interpreter; fails the test on any non-zero exit (a signal included)."""
    return run_python(PRELUDE + textwrap.dedent(code), env, timeout)


@needs_kernel
def test_mixed_dtypes_and_devices_are_refused():
    # a float64 model fed a float32 batch returned values near 1e19 before the checks
    _run("""
    m = LSTMWorldModel(backend="native").double()
    x, y = torch.randn(16, 9, 19), torch.randn(16, 9, 6)
    refuses(lambda: m.sequence_sse_features(x, y), "x", "dtype")
    refuses(lambda: m.forward_features(x), "x", "dtype")
    refuses(lambda: m.free_run_features(x[..., :13], x[:, 0, 13:]), "x_ctrl", "dtype")
    m32 = LSTMWorldModel(backend="native")
    refuses(lambda: m32.sequence_sse_features(x, y.double()), "y", "dtype")
    refuses(lambda: m32.free_run_sse_features(x[..., :13], x[:, 0, 13:].double(), y), "p0", "dtype")
    refuses(lambda: m32.forward_features(x.to("meta")), "x", "device")
    layer = PeepholeLSTM(19, 10, backend="native")
    refuses(lambda: layer(x, (torch.zeros(16, 10, dtype=torch.float64), torch.zeros(16, 10))), "state h")
    refuses(lambda: layer(x, (torch.zeros(16, 10), torch.zeros(16, 10, device="meta"))), "state c")
    refuses(lambda: layer(x, readout=(torch.zeros(6, 10, dtype=torch.float64), torch.zeros(6))), "readout")
    print("ok")
    """)


@needs_kernel
def test_wrong_shapes_of_the_free_running_inputs_are_refused():
    # a wrongly shaped p0 or x_ctrl returned a tensor of the right shape or segfaulted before
    _run("""
    for M in (None, 3):
        m = LSTMWorldModel(num_models=M, backend="native")
        lead = () if M is None else (M,)
        y = torch.randn(*lead, 16, 9, 6)
        good_x, good_p = torch.randn(*lead, 16, 9, 13), torch.randn(*lead, 16, 6)
        for x_ctrl, p0, name in ((good_x, torch.randn(*lead, 16, 5), "p0"), (good_x, torch.randn(*lead, 15, 6), "p0"),
                                 (good_x, torch.randn(16, 9, 6), "p0"), (torch.randn(*lead, 16, 9, 12), good_p, "x_ctrl"),
                                 (torch.randn(*lead, 16, 9, 19), good_p, "x_ctrl"), (torch.randn(16, 13), good_p, "x_ctrl")):
            refuses(lambda: m.free_run_features(x_ctrl, p0), name)
            if M is None or x_ctrl.dim() == 4:
                refuses(lambda: m.free_run_sse_features(x_ctrl, p0, y), name)
    print("ok")
    """)


@needs_kernel
def test_every_kernel_argument_is_checked_before_c():
    # each tensor handed to the lane kernel, the per-sequence scan and the rollout, replaced by one
    # of the wrong shape, dtype, device or layout: a ValueError naming it, never a call into C
    _run("""
    T, M, B, I, H, P = 5, 2, 16, 19, 10, 6
    lanes = _native.lane_count()
    C = -(-B // lanes)
    f = lambda *s: torch.zeros(*s)
    def fwd_args():
        return dict(x=f(M, B, T, I), w_ih=f(M, 4 * H, I), bias=f(M, 4 * H), w_hh=f(M, 4 * H, H), w_p=f(M, 3, H),
                    w_o=f(M, P, H), b_o=f(M, P), h0=f(M, B, H), c0=f(M, B, H), p0=None, keep=f(M, B, T, 1),
                    work=_native_work(), hs=None, cs=None, ys=f(M, B, T, P), hN=f(M, B, H), cN=f(M, B, H),
                    target=f(M, B, T, P), err=f(M, B))
    from curio.world_models._scratch import aligned_empty
    def _native_work():
        return aligned_empty(torch.empty(1), (M, C, T, I + 6 * H, lanes))
    dims = (T, M, B, I, H, P, 0, 0)
    _native.lane_forward_call(1, dims, **fwd_args())  # the good call runs
    names = {"w_ih": "weight_ih", "w_hh": "weight_hh", "w_p": "weight_peephole", "w_o": "head weight", "b_o": "head bias"}
    for key, val in fwd_args().items():
        if val is None:
            continue
        label = names.get(key, key)
        bads = [val[..., :-1].contiguous(), val.double(), val.to("meta")]
        if val.dim() > 1 and key not in ("x", "target"):
            bads.append(val.transpose(-1, -2) if val.shape[-1] != val.shape[-2] else val.flip(-1).as_strided(val.shape, (*val.stride()[:-2], 1, val.shape[-2])))
        if key in ("x", "target"):
            bads.append(torch.zeros(*val.shape[:-1], 2 * val.shape[-1])[..., ::2])
        for bad in bads:
            a = fwd_args(); a[key] = bad
            refuses(lambda: _native.lane_forward_call(1, dims, **a), label)
    a = fwd_args(); a["p0"] = f(M, B, P)
    refuses(lambda: _native.lane_forward_call(1, dims, **a), "p0")
    # the backward call
    def bwd_args():
        return dict(work=_native_work(), w_ih=f(M, 4 * H, I), w_hh=f(M, 4 * H, H), w_p=f(M, 3, H), w_o=f(M, P, H), c0=f(M, B, H),
                    keep=None, d_hs=None, d_cs=None, d_ys=f(M, B, T, P), d_hN=f(M, B, H), d_cN=f(M, B, H), dx=f(M, B, T, I),
                    d_w_ih=f(M, 4 * H, I), d_bias=f(M, 4 * H), d_w_hh=f(M, 4 * H, H), d_peep=f(M, 3, H), d_w_o=f(M, P, H),
                    d_b_o=f(M, P), dh0=f(M, B, H), dc0=f(M, B, H), d_p0=None,
                    room=aligned_empty(torch.empty(1), (1, T, 5 * H + P, lanes)), ydiff=None, d_err=None)
    _native.lane_backward_call(1, dims, **bwd_args())
    bwd_names = {"w_ih": "weight_ih", "w_hh": "weight_hh", "w_p": "weight_peephole", "w_o": "head weight", "d_ys": "grad ys",
                 "d_hN": "grad hN", "d_cN": "grad cN", "dx": "grad x", "d_w_ih": "grad weight_ih", "d_bias": "grad bias",
                 "d_w_hh": "grad weight_hh", "d_peep": "grad weight_peephole", "d_w_o": "grad head weight",
                 "d_b_o": "grad head bias", "dh0": "grad h0", "dc0": "grad c0"}
    for key, val in bwd_args().items():
        if val is None:
            continue
        for bad in (val[..., :-1].contiguous(), val.double()):
            a = bwd_args(); a[key] = bad
            refuses(lambda: _native.lane_backward_call(1, dims, **a), f"native kernel: {bwd_names.get(key, key)} must")
    # the per-sequence scan and rollout
    sd = (T, M, B, H)
    def scan_args(d=torch.float64):
        z = lambda *s: torch.zeros(*s, dtype=d)
        return [z(M, B, T, 4 * H), z(M, 4 * H, H), z(M, 3, H), z(M, B, H), z(M, B, H), None,
                z(M, B, T, 4 * H), z(M, B, T, H), z(M, B, T, H), z(M, B, T, H)]
    _native.scan_forward_call(sd, *scan_args())
    scan_names = ["xp", "weight_hh", "weight_peephole", "h0", "c0", "keep", "gates", "hs", "cs", "tcs"]
    for i, val in enumerate(scan_args()):
        if val is None:
            continue
        a = scan_args(); a[i] = val[..., :-1].contiguous()
        refuses(lambda: _native.scan_forward_call(sd, *a), f"native kernel: {scan_names[i]} must have shape")
        a = scan_args(); a[i] = val.float()
        # xp sets the dtype: a float32 xp makes the next argument the odd one out
        refuses(lambda: _native.scan_forward_call(sd, *a), f"native kernel: {scan_names[i] if i else 'weight_hh'} must be torch.")
    rd = (T, M, B, H, P)
    def roll_args():
        z = lambda *s: torch.zeros(*s, dtype=torch.float64)
        return [z(T, M, B, 4 * H), z(M, B, P), z(M, 4 * H, H + P), None, z(M, P, H), z(M, P),
                z(T, M, B, 4 * H), z(T, M, B, H), z(T, M, B, H), z(T, M, B, H), z(T, M, B, P)]
    _native.rollout_forward_call(rd, True, *roll_args())
    roll_names = ["xs", "p0", "weight_rec", "weight_peephole", "head weight", "head bias", "gates", "hs", "cs", "tcs", "ps"]
    for i, val in enumerate(roll_args()):
        if val is None:
            continue
        a = roll_args(); a[i] = val[..., :-1].contiguous()
        refuses(lambda: _native.rollout_forward_call(rd, True, *a), f"native kernel: {roll_names[i]} must have shape")
    # the per-sequence layer (projection, scan and readout in one call), both ways; a single
    # model's 2-D weights are taken as [1, ...] only when M == 1
    qd = (T, M, 3, I, H, P)
    def seq_args(d=torch.float64):
        z = lambda *s: torch.zeros(*s, dtype=d)
        return {"x": z(M, 3, T, I), "weight_ih": z(M, 4 * H, I), "bias": z(M, 4 * H), "weight_hh": z(M, 4 * H, H),
                "weight_peephole": z(M, 3, H), "h0": z(M, 3, H), "c0": z(M, 3, H), "keep": z(M, 3, T, 1), "head weight": z(M, P, H),
                "head bias": z(M, P)}
    outs = _native.seq_forward_call(qd, *seq_args().values())
    assert [tuple(o.shape) for o in outs] == [(M, 3, T, P), (M, 3, H), (M, 3, H)] + [(M, 3, T, 4 * H if i == 2 else H) for i in range(4)]
    for key, val in seq_args().items():
        # (x sets the dtype: a float32 x makes the first weight the odd one out)
        for bad, word in ((val[..., :-1].contiguous(), key), (val.float(), key if key != "x" else "weight_ih"), (val.to("meta"), key),
                          (torch.zeros(*val.shape[:-1], 2 * val.shape[-1], dtype=val.dtype)[..., ::2], key)):
            a = seq_args(); a[key] = bad
            refuses(lambda: _native.seq_forward_call(qd, *a.values()), word)
    a = seq_args(); a["weight_ih"] = a["weight_ih"][0]
    refuses(lambda: _native.seq_forward_call(qd, *a.values()), "weight_ih")
    a = seq_args(); a["x"] = torch.zeros(M, 3, 0, I, dtype=torch.float64); a["keep"] = None
    refuses(lambda: _native.seq_forward_call((0, M, 3, I, H, P), *a.values()), "at least one step")
    ys, hN, cN, hs, cs, gates, tcs = outs
    def seq_bwd_args():
        q = seq_args()
        return {"x": q["x"], "weight_ih": q["weight_ih"], "weight_hh": q["weight_hh"], "weight_peephole": q["weight_peephole"],
                "h0": q["h0"], "c0": q["c0"], "keep": q["keep"], "head weight": q["head weight"], "gates": gates, "hs": hs, "cs": cs,
                "tcs": tcs, "grad ys": torch.ones_like(ys), "grad hN": torch.ones_like(hN), "grad cN": None}
    grads = _native.seq_backward_call(qd, *seq_bwd_args().values(), True)
    assert grads[0].shape == (M, 3, T, I) and grads[1].shape == (M, 4 * H, I) and grads[4].shape == (M, 3, H)
    for key, val in seq_bwd_args().items():
        if val is None:
            continue
        for bad, word in ((val[..., :-1].contiguous(), key), (val.float(), key if key != "x" else "weight_ih")):
            a = seq_bwd_args(); a[key] = bad
            refuses(lambda: _native.seq_backward_call(qd, *a.values(), True), word)
    print("ok")
    """)


@needs_kernel
def test_a_large_hidden_size_runs_like_the_torch_backend():
    # hidden_size=1000 segfaulted in the backward pass (a stack array sized by the model)
    _run("""
    for B in (1, 16):
        layer = PeepholeLSTM(19, 1000, backend="native", init_range=0.05, generator=torch.Generator().manual_seed(0))
        x = torch.randn(B, 4, 19, generator=torch.Generator().manual_seed(1), requires_grad=True)
        res = {}
        for be in ("native", "torch"):
            layer.backend = be
            out, (h, c) = layer(x)
            res[be] = (out, c, *torch.autograd.grad(out.sum() + c.sum(), [x, *layer.parameters()]))
        for a, b in zip(res["native"], res["torch"]):
            torch.testing.assert_close(a, b, atol=1e-4, rtol=1e-3)
        w, b = 0.05 * torch.randn(6, 1000), torch.zeros(6)
        ys = {}
        for be in ("native", "torch"):  # with a readout: at B=1 the per-sequence layer's one C call each way
            layer.backend = be
            y = layer(x, readout=(w, b))[0]
            ys[be] = (y, *torch.autograd.grad(y.pow(2).sum(), [x, *layer.parameters()]))
        for a, b_ in zip(ys["native"], ys["torch"]):
            torch.testing.assert_close(a, b_, atol=1e-4, rtol=1e-3)
    m = LSTMWorldModel(hidden_size=1000, num_models=2, backend="native")
    e = m.free_run_sse_features(torch.randn(2, 16, 5, 13), torch.randn(2, 16, 6), torch.randn(2, 16, 5, 6))
    e.sum().backward()
    assert torch.isfinite(m.lstm.weight_hh.grad).all()
    print("ok")
    """, timeout=400)


@needs_kernel
def test_nan_anywhere_in_the_input_gives_nan_outputs_and_loss():
    # one NaN in a batch of 16 gave a finite loss and NaN gradients before (the vector clamp dropped it)
    _run("""
    for M in (None, 2):
        lead = () if M is None else (M,)
        m = LSTMWorldModel(num_models=M, backend="native")
        for B in (2, 16):
            x, y = torch.randn(*lead, B, 9, 19), torch.randn(*lead, B, 9, 6)
            x[..., 1, 4, 8] = float("nan")  # an effector feature: the teacher-forced and the free-running input
            e = m.sequence_sse_features(x, y)
            assert torch.isnan(e[..., 1]).all() and not torch.isnan(e[..., 0]).any(), e
            assert torch.isnan(e.mean())
            m.zero_grad(); e.mean().backward()
            assert torch.isnan(m.lstm.weight_ih.grad).any()
            ef = m.free_run_sse_features(x[..., :13], x[..., 0, 13:], y)
            assert torch.isnan(ef[..., 1]).all() and not torch.isnan(ef[..., 0]).any()
            pred = m.forward_features(x)[0]
            assert torch.isnan(pred[..., 1, 4:, :]).all() and not torch.isnan(pred[..., 0, :, :]).any()
            big = torch.full_like(x, 1e30); big[..., 0, 0, 0] = float("nan")
            assert torch.isnan(m.forward_features(big)[0][..., 0, :, :]).all()
    print("ok")
    """)


@needs_kernel
def test_non_contiguous_inputs_give_the_torch_results():
    _run("""
    g = torch.Generator().manual_seed(0)
    layer = PeepholeLSTM(19, 10, num_models=2, init_range=0.3, generator=g, backend="native")
    x = torch.randn(2, 9, 16, 19, generator=g).transpose(1, 2)          # [2, 16, 9, 19], strided
    h0 = torch.randn(2, 10, 16, generator=g).transpose(1, 2)
    c0 = torch.randn(16, 2, 10, generator=g).transpose(0, 1)
    w = torch.randn(2, 10, 6, generator=g).transpose(1, 2)
    b = torch.randn(6, 2, generator=g).t()
    outs = {}
    for be in ("native", "torch"):
        layer.backend = be
        outs[be] = layer(x, (h0, c0), readout=(w, b))[0]
    torch.testing.assert_close(outs["native"], outs["torch"], atol=1e-5, rtol=1e-4)
    print("ok")
    """)


@needs_kernel
def test_threads_at_once_give_the_results_each_gives_alone_and_a_fork_works():
    # two Python threads with two kernel threads gave wrong results, then SIGSEGV, before
    out = _run("""
    import faulthandler
    faulthandler.dump_traceback_later(180, exit=True)  # a hang prints every thread's stack before the 240 s limit
    set_kernel_threads(2)
    models = [LSTMWorldModel(num_models=4, backend="native", generator=torch.Generator().manual_seed(i)) for i in range(3)]
    g = torch.Generator().manual_seed(0)
    data = [(torch.randn(4, 16, 30, 19, generator=g), torch.randn(4, 16, 30, 6, generator=g)) for _ in range(3)]
    def run(i):
        m = models[i]; x, y = data[i]
        e = m.sequence_sse_features(x, y) + m.free_run_sse_features(x[..., :13], x[..., 0, 13:], y)
        return [e.detach(), *torch.autograd.grad(e.sum(), list(m.parameters()))]
    alone = [run(i) for i in range(3)]
    bad = []
    def worker(i):
        for _ in range(20):
            if not all(torch.equal(a, b) for a, b in zip(run(i), alone[i])):
                bad.append(i)
    ts = [threading.Thread(target=worker, args=(i,)) for i in range(3)]
    [t.start() for t in ts]; [t.join() for t in ts]
    assert not bad, bad
    # fork while another thread is inside the kernel (the pool busy, its worker mid-part): the child
    # computes the same numbers. The busy thread calls the kernel's forward pass and nothing else of
    # torch, so what the child inherits mid-call is the kernel's state alone. A child that hangs is
    # killed after 60 s, and the failure shows where its threads were (gdb's stacks, where gdb is
    # installed). (The child cannot arm faulthandler itself: re-arming a timer the parent armed
    # deadlocks in a forked child.)
    from curio.world_models._functions import lane_forward
    def hung_child(pid):
        import shutil, subprocess
        out = []
        for tid in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{tid}/stat") as f, open(f"/proc/{pid}/task/{tid}/wchan") as w:
                out.append(f"{tid} {f.read().rsplit(')', 1)[1].split()[0]} {w.read()}")
        if shutil.which("gdb"):
            gdb = subprocess.run(["gdb", "-p", str(pid), "-batch", "-ex", "thread apply all bt 25"], capture_output=True, text=True, timeout=60)
            out.append(gdb.stdout[-6000:])
        return "\\n".join(out)
    g = torch.Generator().manual_seed(1)
    M, B, T, I, H, P = 4, 64, 60, 19, 10, 6
    args = [torch.randn(*s, generator=g) for s in ((M, B, T, I), (M, 4 * H, I), (M, 4 * H), (M, 4 * H, H), (M, 3, H), (M, B, H), (M, B, H))]
    head = [torch.randn(M, P, H, generator=g), torch.randn(M, P, generator=g)]
    calls = [0]
    stop = threading.Event()
    def busy():
        while not stop.is_set():
            lane_forward(*args, None, *head, None, False, None, 2)
            calls[0] += 1
    t = threading.Thread(target=busy); t.start()
    while calls[0] < 3:
        time.sleep(0.001)
    codes = []
    for k in range(8):
        time.sleep(0.0007 * k)  # different points of the busy thread's call
        pid = os.fork()
        if pid == 0:
            ok = all(torch.equal(a, b) for a, b in zip(run(1), alone[1]))
            os._exit(0 if ok else 3)
        deadline = time.monotonic() + 60
        while not (done := os.waitpid(pid, os.WNOHANG))[0]:
            if time.monotonic() > deadline:
                where = hung_child(pid)
                os.kill(pid, 9); os.waitpid(pid, 0)
                raise AssertionError(f"fork {k}: the child hung; its threads:\\n{where}")
            time.sleep(0.002)
        codes.append(os.waitstatus_to_exitcode(done[1]))
    stop.set(); t.join()
    assert codes == [0] * 8, codes
    assert calls[0] > 3  # the busy thread kept calling while the parent forked
    # an idle process uses no CPU: the kernel's workers end up asleep (not running, not spinning) between calls
    def running():
        me, out = threading.get_native_id(), []
        for tid in map(int, os.listdir("/proc/self/task")):
            try:
                with open(f"/proc/self/task/{tid}/stat") as f:
                    state = f.read().rsplit(")", 1)[1].split()[0]
            except FileNotFoundError:
                continue
            if tid != me and state == "R":
                out.append(tid)
        return out
    deadline = time.monotonic() + 60  # only a thread that never sleeps fails here
    while running():
        assert time.monotonic() < deadline, f"threads {running()} kept running in an idle process"
        time.sleep(0.01)
    for _ in range(50):  # and they stay asleep
        assert not running(), running()
        time.sleep(0.01)
    print("threads", len(os.listdir("/proc/self/task")))
    """)
    assert int(out.split("threads")[-1]) >= 2  # the main thread and at least one kernel worker were looked at


def test_an_unbuilt_corrupt_or_stale_kernel_is_visible_and_rebuilt(tmp_path):
    # no compiler inside forward: a cache without the library means the native backend is
    # unavailable (one warning; native raises saying why; auto runs torch); the build command
    # builds it; a corrupt or stale library is refused and rebuilt
    _run("""
    import logging, io, json
    from pathlib import Path
    stream = io.StringIO()
    logging.getLogger("curio.world_models").addHandler(logging.StreamHandler(stream))
    from curio.world_models import available_backends
    assert available_backends()["native"].startswith("unavailable: it is not built"), available_backends()
    assert _native.kernel_flags() is None and _native.lane_count() == 0
    m = LSTMWorldModel()
    m.forward_features(torch.randn(16, 9, 19)); m.forward_features(torch.randn(16, 9, 19))
    assert stream.getvalue().count("native LSTM kernel is unavailable") == 1, stream.getvalue()
    assert m.lstm.resolve(torch.randn(2, 3, 19)) == "torch"
    try:
        LSTMWorldModel(backend="native").forward_features(torch.randn(16, 9, 19))
        raise AssertionError("native ran without a kernel")
    except RuntimeError as e:
        assert "not built" in str(e) and "build_kernel" in str(e), e
    from curio.world_models import build_kernel
    assert build_kernel.main(["--cflags=-O1"]) == 0
    assert _native.kernel_status()[0]
    flags = _native.kernel_flags()  # the flags of the manifest that vouched for the library now loaded
    assert "-O1" in flags and "-O3" not in flags, flags
    assert flags == json.loads(_native._slot()[1].read_text())["flags"]
    print("ok")
    """, env={"CURIO_KERNEL_CACHE": str(tmp_path)})
    import json

    from curio.world_models import _native

    lib, manifest = _native._slot(tmp_path)
    data = lib.read_bytes()
    lib.write_bytes(data[: len(data) // 2])  # corrupt (truncated), while no process has it loaded
    rebuild = """
    ok, why = _native.kernel_status()
    assert not ok and "{word}" in why, why
    from curio.world_models import build_kernel
    assert build_kernel.main(["--cflags=-O1"]) == 0
    assert _native.kernel_status()[0]
    print("ok")
    """
    _run(rebuild.format(word="corrupt"), env={"CURIO_KERNEL_CACHE": str(tmp_path)})
    assert lib.read_bytes() != data[: len(data) // 2]
    meta = json.loads(manifest.read_text())
    meta["source_sha256"] = "0" * 64  # as if built from another version of the source
    manifest.write_text(json.dumps(meta))
    _run(rebuild.format(word="stale"), env={"CURIO_KERNEL_CACHE": str(tmp_path)})
    assert json.loads(manifest.read_text())["source_sha256"] != "0" * 64


def test_no_kernel_env_and_a_failing_build():
    _run("""
    from curio.world_models import available_backends
    assert available_backends()["native"] == "unavailable: CURIO_NO_KERNEL is set"
    try:
        PeepholeLSTM(3, 4, backend="native")(torch.randn(2, 5, 3))
        raise AssertionError("native ran")
    except RuntimeError as e:
        assert "CURIO_NO_KERNEL" in str(e)
    from curio.world_models import build_kernel
    assert build_kernel.main(["--cflags", "-O3 --no-such-flag"]) == 1
    assert build_kernel.main(["--cflags", "-O3 --no-such-flag", "--optional"]) == 0
    print("ok")
    """, env={"CURIO_NO_KERNEL": "1", "CURIO_KERNEL_CACHE": "/tmp/curio-test-nokernel"})


@pytest.mark.slow
@needs_kernel
def test_kernel_is_clean_under_address_and_undefined_behaviour_sanitizers(tmp_path):
    # the kernel built with -fsanitize=address,undefined (errors abort) and run through every entry
    # point: stacks and single models, lane groups full and padded, small batches, float64, free
    # running, the fused errors, several kernel threads and a large hidden size
    import shutil

    cc = shutil.which("gcc")
    if cc is None:
        pytest.skip("no gcc")
    libs = [subprocess.run([cc, f"-print-file-name={n}"], capture_output=True, text=True).stdout.strip() for n in ("libasan.so", "libubsan.so")]
    if not all(os.path.isabs(p) and os.path.exists(p) for p in libs):
        pytest.skip("no sanitizer runtime")
    flags = "-O1 -g -march=native -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer"
    env = {"CURIO_KERNEL_CACHE": str(tmp_path)}
    _run(f"""
    from curio.world_models import build_kernel
    assert build_kernel.main(["--cflags", "{flags}", "--cache", "{tmp_path}"]) == 0
    """, env=env)
    out = _run("""
    set_kernel_threads(2)
    assert _native.kernel_status()[0], _native.kernel_status()
    for M in (None, 3):
        for B in (1, 5, 16, 21):
            for peephole in (True, False):
                m = LSTMWorldModel(num_models=M, backend="native", residual=True, peephole=peephole)
                lead = () if M is None else (M,)
                x, y = torch.randn(*lead, B, 9, 19), torch.randn(*lead, B, 9, 6)
                is_init = torch.rand(*lead, B, 9) < 0.2
                loss = (m.sequence_sse_features(x, y).sum() + m.free_run_sse_features(x[..., :13], x[..., 0, 13:], y).sum()
                        + m.forward_features(x, None, is_init)[0].sum() + m.free_run_features(x[..., :13], x[..., 0, 13:]).sum())
                loss.backward()
                md = m.clone().double()
                (md.forward_features(x.double(), None, is_init)[0].sum()
                 + md.free_run_features(x[..., :13].double(), x[..., 0, 13:].double()).sum()).backward()
    big = PeepholeLSTM(19, 300, backend="native")
    for B in (1, 16):
        out, _ = big(torch.randn(B, 4, 19, requires_grad=True)); out.sum().backward()
        out, _ = big(torch.randn(B, 4, 19, requires_grad=True), readout=(torch.randn(6, 300), torch.randn(6))); out.sum().backward()
    print("sanitized ok")
    """, env={**env, "LD_PRELOAD": ":".join(libs), "ASAN_OPTIONS": "detect_leaks=0:abort_on_error=1"}, timeout=600)
    assert "sanitized ok" in out


@needs_kernel
def test_a_cache_that_others_can_write_is_not_trusted(tmp_path):
    # the cache holds code this process runs: a folder, library or manifest that another user could change is refused
    import shutil
    import stat

    from curio.world_models import _native

    lib, manifest = _native._slot()
    cache = tmp_path / "kernels"
    cache.mkdir(mode=0o700)
    mine_lib, mine_manifest = _native._slot(cache)
    shutil.copy2(lib, mine_lib), shutil.copy2(manifest, mine_manifest)
    os.chmod(mine_lib, 0o755), os.chmod(mine_manifest, 0o644)
    assert _native._check_slot(mine_lib, mine_manifest)[0] is not None
    for path, mode, word in ((cache, 0o777, "can be written by other users"), (cache, 0o720, "can be written"),
                             (mine_lib, 0o757, "other users can write it"), (mine_manifest, 0o664, "other users can write it")):
        before = stat.S_IMODE(path.stat().st_mode)
        os.chmod(path, mode)
        data, why = _native._check_slot(mine_lib, mine_manifest)
        assert data is None and word in why and str(path.name) in why, why
        os.chmod(path, before)
    os.chmod(cache, 0o1777)  # sticky, like /tmp: others cannot replace what is in it
    assert _native._check_slot(mine_lib, mine_manifest)[0] is not None
    os.chmod(cache, 0o700)
    mine_lib.unlink()
    mine_lib.symlink_to(lib)
    assert "not a plain file" in _native._check_slot(mine_lib, mine_manifest)[1]
    mine_lib.unlink()
    shutil.copy2(lib, mine_lib)
    os.chmod(cache, 0o777)
    _run("""
    ok, why = _native.kernel_status()
    assert not ok and "not trusted" in why and "chmod go-w" in why, why
    try:
        PeepholeLSTM(3, 4, backend="native")(torch.randn(2, 5, 3))
        raise AssertionError("native ran from an untrusted cache")
    except RuntimeError as e:
        assert "not trusted" in str(e), e
    from curio.world_models import build_kernel
    assert build_kernel.main(["--cflags=-O1"]) == 1  # nor is anything compiled into it
    print("ok")
    """, env={"CURIO_KERNEL_CACHE": str(cache)})
