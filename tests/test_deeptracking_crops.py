"""Random training crops (deeptracking.crops): margins, slicing, refusals, and the loss on a crop-sized grid."""

import numpy as np
import pytest
import torch

from deeptracking.crops import check_croppable, crop_batch, draw_offsets, margin_mask, scored_fraction
from deeptracking.models import get_spec
from trackcmp.simulate.discs import write_discs_sequence
from deeptracking.batches import Batch
from deeptracking.config import TrainConfig
from deeptracking.train import train
from trackcmp.geometry import GridGeometry

pytestmark = pytest.mark.usefixtures("one_torch_thread")

GEOM = GridGeometry.centred(4.0, 0.4)  # 11 x 11 cells


def test_margin_leaves_out_only_inner_edges():
    # 10 x 10 grid, 6-cell crop at row 0, col 2, margin 2: the top edge is the grid's (kept), the
    # bottom edge (row 6 < 10) and both side edges (cols 2 > 0 and 8 < 10) are inner
    keep = margin_mask((0, 2), 6, (10, 10), 2)
    expect = np.zeros((6, 6), bool)
    expect[0:4, 2:4] = True
    np.testing.assert_array_equal(keep, expect)
    assert margin_mask((0, 0), 10, (10, 10), 3).all()  # the whole grid: no inner edge
    assert margin_mask((4, 4), 6, (10, 10), 0).all()
    assert scored_fraction(6, (10, 10), 2, np.array([[0, 2]])) == pytest.approx(8 / 100)


def test_crop_batch_slices_every_tensor_at_its_window_offset():
    B, T, H, W = 2, 3, 9, 10
    vals = torch.arange(B * T * H * W, dtype=torch.float32).view(B, T, H, W)
    b = Batch(torch.stack([vals, -vals], 2), vals + 0.5, torch.ones(B, T, H, W), torch.zeros(B, T, 3, dtype=torch.float64),
              np.zeros(T, bool))
    offsets = np.array([[0, 0], [3, 4]])
    c = crop_batch(b, offsets, 5, 1)
    assert c.inputs.shape == (B, T, 2, 5, 5) and c.target.shape == (B, T, 5, 5)
    assert torch.equal(c.inputs[1, :, 1], -vals[1, :, 3:8, 4:9])
    assert torch.equal(c.target[0], vals[0, :, 0:5, 0:5] + 0.5)
    # window 0 touches the grid's top and left edges only: its last row and column are margin
    assert c.weight[0, 0].sum() == 16 and c.weight[0, 0, 4].sum() == 0 and c.weight[0, 0, :, 4].sum() == 0
    # window 1 (rows 3-7 of 9, cols 4-8 of 10) is inside on all four sides
    assert c.weight[1, 0].sum() == 9
    assert c.visibility is None  # none given, none made
    # every frame's visibility (what the --f1-cells dynamic term finds the static structure in) is cut alike
    v = crop_batch(Batch(b.inputs, b.target, b.weight, b.egomotion, b.hidden_mask, vals * 2), offsets, 5, 1)
    assert v.visibility.shape == (B, T, 5, 5) and torch.equal(v.visibility[1], 2 * vals[1, :, 3:8, 4:9])
    with pytest.raises(ValueError, match="3 crop offsets"):
        crop_batch(b, np.zeros((3, 2), int), 5, 1)


def test_offsets_are_uniform_over_the_grid_and_seeded():
    a = draw_offsets(np.random.default_rng(0), 500, (20, 30), 8)
    assert a.min() == 0 and a[:, 0].max() == 12 and a[:, 1].max() == 22
    np.testing.assert_array_equal(a, draw_offsets(np.random.default_rng(0), 500, (20, 30), 8))


def test_architectures_that_cannot_be_cropped_are_refused_clearly():
    with pytest.raises(ValueError, match="per-pixel bias maps.*drop --crop"):
        check_croppable(get_spec("gru3dilconvbias_48"), (101, 101), 48, 8, False)
    with pytest.raises(ValueError, match="spatial transformer"):
        check_croppable(get_spec("gru3dilconv_48"), (101, 101), 48, 8, True)
    with pytest.raises(ValueError, match="does not fit"):
        check_croppable(get_spec("gru3dilconv_48"), (101, 101), 102, 8, False)
    with pytest.raises(ValueError, match="scores no cell"):
        check_croppable(get_spec("gru3dilconv_48"), (101, 101), 16, 8, False)
    with pytest.raises(ValueError, match="per-pixel bias maps"):
        TrainConfig(arch="gru3dilconvbias_16", crop=8).validate()
    check_croppable(get_spec("gru3dilconv_48"), (101, 101), 101, 8, False)  # the full grid is fine


@pytest.fixture(scope="module")
def small_seq(tmp_path_factory):
    return write_discs_sequence(tmp_path_factory.mktemp("seq") / "d.tcseq", GEOM, frames=60, discs=2, seed=4)


def _cfg(**kw):
    base = dict(arch="gru3dilconv_16", seq_len=8, shown=4, hidden=4, batch=2, steps=1, lr=3e-3,
                val_every=100, checkpoint_every=100, val_windows=2, progress=False)
    base.update(kw)
    return TrainConfig(**base)


def test_crop_training_on_a_crop_sized_grid_equals_full_grid_training(small_seq, tmp_path):
    full = train(small_seq, tmp_path / "full", _cfg())
    crop = train(small_seq, tmp_path / "crop", _cfg(crop=11))
    assert crop.history[0]["train_loss"] == pytest.approx(full.history[0]["train_loss"], rel=1e-6)
    a = torch.load(full.checkpoint, weights_only=False)["model"]
    b = torch.load(crop.checkpoint, weights_only=False)["model"]
    for k in a:
        torch.testing.assert_close(a[k], b[k])


def test_crop_training_trains_smaller_windows_and_counts_scored_cells(small_seq, tmp_path):
    r = train(small_seq, tmp_path / "c", _cfg(crop=7, crop_margin=1, steps=3))
    assert r.step == 3 and np.isfinite(r.history[-1]["train_loss"])
    # frames/s counts scored cells only: between (7 - 2)^2 and 7^2 of the 11 x 11 grid's per window frame
    last = r.history[-1]
    frames = last["frames_per_s"] * last["elapsed_s"]
    assert 3 * 2 * 8 * 25 / 121 - 1e-6 <= frames <= 3 * 2 * 8 * 49 / 121 + 1e-6
