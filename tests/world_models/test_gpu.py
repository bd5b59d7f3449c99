"""The world model on a CUDA device: the torch backend, training and cross-validation (skipped without CUDA)."""

from __future__ import annotations

import textwrap

import pytest
import torch

from _snippets import REFUSES, run_python

from curio.world_models import (
    LSTMWorldModel,
    cross_validate,
    fit,
    make_synthetic_pushes,
    make_train_config,
    open_loop_forecast,
    sequence_errors,
)
from curio.world_models._native import kernel_status

pytestmark = pytest.mark.gpu


class _DeviceRecorder(torch.overrides.TorchFunctionMode):
    """Records the device of every tensor a torch function returns."""

    def __init__(self):
        super().__init__()
        self.cpu: set[str] = set()
        self.cuda = 0

    def __torch_function__(self, func, types, args=(), kwargs=None):
        out = func(*args, **(kwargs or {}))
        for t in out if isinstance(out, (tuple, list)) else (out,):
            if isinstance(t, torch.Tensor):
                if t.device.type == "cpu":
                    self.cpu.add(getattr(func, "__name__", str(func)))
                else:
                    self.cuda += 1
        return out


def test_auto_runs_torch_on_cuda_and_matches_the_cpu():
    data = make_synthetic_pushes(6, T=11)
    cpu = LSTMWorldModel(generator=torch.Generator().manual_seed(0), backend="torch")
    cpu.fit_normalization(data)
    gpu = cpu.clone().to("cuda")
    gpu.backend = "auto"
    assert gpu.lstm.resolve(torch.zeros(1, device="cuda")) == "torch"
    torch.testing.assert_close(sequence_errors(gpu, data).cpu(), sequence_errors(cpu, data), atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(open_loop_forecast(gpu, data).cpu(), open_loop_forecast(cpu, data), atol=1e-4, rtol=1e-4)
    out = gpu(data.clone().to("cuda"))
    assert out["next", "polyflap_pose_pred"].device.type == "cuda"


@pytest.mark.skipif(not kernel_status()[0], reason=f"the native kernel is unavailable: {kernel_status()[1]}")
def test_native_refuses_cuda_tensors():
    # in a fresh interpreter: a CUDA pointer that reached the C kernel would crash the process
    out = run_python(REFUSES + textwrap.dedent("""
        import torch
        from curio.world_models import LSTMWorldModel
        model = LSTMWorldModel(backend="native", device="cuda")
        refuses(lambda: model.forward_features(torch.zeros(2, 5, 19, device="cuda")), "native backend runs on the CPU only",
                "cuda")
        print("ok")
    """))
    assert out.strip().endswith("ok")


def test_fit_and_cross_validation_run_on_the_model_device():
    data = make_synthetic_pushes(24, T=11)
    cfg = make_train_config(max_epochs=3, open_loop_weight=0.01, input_noise=0.01)
    model = LSTMWorldModel(num_models=2, generator=torch.Generator().manual_seed(0), device="cuda")
    train = torch.stack([data[:16], data[4:20]]).to("cuda")
    test = torch.stack([data[16:], data[:8]]).to("cuda")
    rec = _DeviceRecorder()
    with rec:
        res = fit(model, train, test, cfg, progress=False, generator=torch.Generator().manual_seed(0))
    assert model.device.type == "cuda" and res.epochs_run == 3 and rec.cuda > 0
    # the only CPU tensors: the shuffles and the noise drawn from the caller's CPU generator
    assert rec.cpu <= {"rand", "randn", "argsort", "to"}, rec.cpu
    cv = cross_validate(data, folds=2, config=cfg, generator=torch.Generator().manual_seed(0), progress=False, device="cuda")
    assert cv.model.device.type == "cuda" and len(cv.fold_sse) == 2
