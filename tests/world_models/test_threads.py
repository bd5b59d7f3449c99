"""Training's one-intra-op-thread step: the same numbers, the caller's thread count kept, other threads untouched."""

from __future__ import annotations

import threading

import pytest
import torch

from curio.world_models import fit, make_synthetic_pushes, make_train_config, make_world_model
from curio.world_models import _threads
from curio.world_models._threads import single_intraop_thread

pytestmark = pytest.mark.skipif(not _threads._thread_local_counts(), reason="torch's parallel backend is not OpenMP")


@pytest.fixture
def two_threads():
    n = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(n)


def _fit_stack(seed: int = 0):
    data = make_synthetic_pushes(24, T=11, seed=seed)
    cfg = make_train_config("default", max_epochs=3, batch_size=4)
    model = make_world_model(cfg, num_models=3, generator=torch.Generator().manual_seed(seed))
    res = fit(model, data[:16], data[16:], cfg, generator=torch.Generator().manual_seed(1), progress=False)
    return model, res


def test_fit_gives_the_same_weights_as_on_the_callers_threads(two_threads, monkeypatch):
    model, res = _fit_stack()
    monkeypatch.setattr(_threads, "SMALL_MODEL_ELEMENTS", 0)  # nothing is small: the caller's 2 threads throughout
    ref, ref_res = _fit_stack()
    assert res.history == ref_res.history
    for (k, a), (_, b) in zip(model.state_dict().items(), ref.state_dict().items()):
        assert torch.equal(a, b), k


def test_fit_restores_the_thread_count_and_leaves_other_threads_alone(two_threads):
    seen: dict[str, int] = {}
    ask, answered = threading.Event(), threading.Event()

    def other() -> None:
        torch.get_num_threads()  # this thread uses torch before the fit starts
        ask.wait(30)
        seen["other"] = torch.get_num_threads()
        answered.set()

    class Logger:
        def log_scalar(self, name, value, step):  # called inside fit
            if not ask.is_set():
                seen["inside"] = torch.get_num_threads()
                ask.set()
                answered.wait(30)

    t = threading.Thread(target=other)
    t.start()
    data = make_synthetic_pushes(12, T=11)
    cfg = make_train_config(max_epochs=1, batch_size=4)
    fit(make_world_model(cfg), data[:8], data[8:], cfg, logger=Logger(), progress=False)
    t.join(30)
    assert seen == {"inside": 1, "other": 2}
    assert torch.get_num_threads() == 2


def test_an_error_inside_restores_the_count_and_large_or_other_models_keep_it(two_threads, monkeypatch):
    with pytest.raises(RuntimeError, match="boom"):
        with single_intraop_thread(torch.nn.Linear(3, 2).parameters()):
            assert torch.get_num_threads() == 1
            raise RuntimeError("boom")
    assert torch.get_num_threads() == 2
    monkeypatch.setattr(_threads, "SMALL_MODEL_ELEMENTS", 7)
    with single_intraop_thread(torch.nn.Linear(3, 2).parameters()):  # 8 elements
        assert torch.get_num_threads() == 2
    with single_intraop_thread(torch.nn.Linear(2, 2).parameters()):  # 6 elements
        assert torch.get_num_threads() == 1
    with single_intraop_thread(torch.nn.Linear(2, 2, device="meta").parameters()):
        assert torch.get_num_threads() == 2
