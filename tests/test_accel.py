"""deeptracking.accel.flush_denormals: subnormal floats read and written as zero, in every torch thread."""

import pytest
import torch

from deeptracking.accel import flush_denormals

SUBNORMAL = 1e-39  # below float32's smallest normal, 1.18e-38


@pytest.fixture
def computing_on_subnormals():
    """Leave the process as the other tests expect it: flushing on (as any training run in it sets it)."""
    flush_denormals(False)
    yield
    flush_denormals(True)


def _surviving_share(n: int = 2_000_000) -> float:
    """Share of a subnormal tensor that survives x 1.0 (an elementwise op torch splits over its threads)."""
    x = torch.full((n,), SUBNORMAL)
    return float(((x * 1.0) != 0).float().mean())


def test_subnormals_survive_without_flushing(computing_on_subnormals):
    if not flush_denormals(False):
        pytest.skip("this CPU has no flush-to-zero flag")
    assert _surviving_share() == 1.0
    assert torch.tensor([SUBNORMAL]).item() > 0  # a store is not arithmetic: the value itself is kept


def test_flushing_reaches_the_workers_already_running(computing_on_subnormals):
    from deeptracking.accel import _loaded_library

    if _loaded_library("libgomp") is None:
        pytest.skip("torch runs no GNU OpenMP here: only threads started after the call flush")
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        assert _surviving_share() == 1.0  # the worker team now runs, started without the flag
        if not flush_denormals(True):
            pytest.skip("this CPU has no flush-to-zero flag")
        assert _surviving_share() == 0.0  # every thread's chunk flushed, not only the calling thread's
        flush_denormals(False)
        assert _surviving_share() == 1.0
    finally:
        torch.set_num_threads(threads)


def test_training_turns_flushing_on(computing_on_subnormals, tmp_path):
    from trackcmp.simulate.discs import write_discs_sequence
    from deeptracking.config import TrainConfig
    from deeptracking.train import train
    from trackcmp.geometry import GridGeometry

    if not flush_denormals(False):
        pytest.skip("this CPU has no flush-to-zero flag")
    geometry = GridGeometry.centred(2.0, 0.4)
    seq = write_discs_sequence(tmp_path / "discs.tcseq", geometry, frames=50, discs=1, radius_m=0.4, speed_mps=1.0, seed=1)
    train(seq, tmp_path / "run", TrainConfig(arch="gru3dilconv_16", seq_len=8, shown=4, hidden=2, batch=1, steps=1,
                                             val_every=1, checkpoint_every=1, val_windows=1, progress=False))
    assert _surviving_share(1000) == 0.0
