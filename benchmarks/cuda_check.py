"""Does training on this accelerator compute what the CPU computes?  The first command of a GPU session.

    python benchmarks/cuda_check.py [--device cuda] [--out DIR]

Three checks, each printed with its numbers, exit status 1 if one fails:

1. **One training step, device against CPU.**  The same weights, the same batch (windows of a
   generated static world), one forward and backward of :func:`deeptracking.loss.training_loss`:
   the loss and the gradient norm must agree to 1e-4 relative, with TF32 off (cuDNN's TF32
   convolutions differ from float32 by ~1e-3; training leaves TF32 on).
2. **The whole loop on the device.**  ``deeptracking.train.train`` for 4 steps on the world stream,
   with a validation and checkpoints, on the device.
3. **Resume on the CPU.**  The device's ``last.pt`` continued to 6 steps on the CPU (a checkpoint
   written on a GPU must load where there is none, RNG state included).

With ``--device cpu`` (no accelerator here) the same code compares the CPU with itself: a dry run
of this script, which is how it is tested before a GPU session.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import torch


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default="cuda", help="the accelerator to check (cpu: a dry run)")
    ap.add_argument("--out", type=Path, default=None, help="where the short runs go, each in a new folder (default: a temporary folder)")
    args = ap.parse_args()

    from deeptracking.data import WorldStreamConfig
    from deeptracking.models import build_model
    from deeptracking.recurrence import Unrolled
    from deeptracking.batches import make_batch
    from deeptracking.config import TrainConfig
    from deeptracking.loss import training_loss
    from deeptracking.train import train
    from trackcmp.geometry import GridGeometry
    from trackcmp.sequence import Sequence
    from trackcmp.simulate.world_sequences import write_worlds_sequence

    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print(f"FAIL: --device {args.device} but torch {torch.__version__} sees no CUDA device")
        return 1
    dev = torch.device(args.device)
    name = torch.cuda.get_device_name(dev) if dev.type == "cuda" else "cpu (dry run)"
    print(f"torch {torch.__version__}; device {dev}: {name}")
    out = args.out or Path(tempfile.mkdtemp(prefix="cuda_check_"))
    out.mkdir(parents=True, exist_ok=True)
    ok = True

    # 1. one step, device against CPU
    geom = GridGeometry.static_default()
    seq = Sequence(write_worlds_sequence(out / "world.tcseq", "val", [0], 60, overwrite=True))
    cfg = TrainConfig(arch="gru3dilconv_48", seq_len=20, shown=10, hidden=10, batch=2)
    results = []
    tf32 = (torch.backends.cudnn.allow_tf32, torch.backends.cuda.matmul.allow_tf32)
    torch.backends.cudnn.allow_tf32 = torch.backends.cuda.matmul.allow_tf32 = False
    try:
        for where in (torch.device("cpu"), dev):
            torch.manual_seed(0)
            model = build_model(cfg.arch, geom.shape).to(where)
            net = Unrolled(model, geom)
            b = make_batch(seq, [0, 30], cfg, 10, 10, where)
            loss = training_loss(net, b, cfg)
            loss.backward()
            grad = torch.sqrt(sum((p.grad.double() ** 2).sum() for p in model.parameters())).item()
            results.append((loss.item(), grad))
    finally:
        torch.backends.cudnn.allow_tf32, torch.backends.cuda.matmul.allow_tf32 = tf32
    (l_cpu, g_cpu), (l_dev, g_dev) = results
    dl, dg = abs(l_dev - l_cpu) / abs(l_cpu), abs(g_dev - g_cpu) / abs(g_cpu)
    step_ok = dl < 1e-4 and dg < 1e-4
    ok &= step_ok
    print(f"{'ok' if step_ok else 'FAIL'}: one step: loss cpu {l_cpu:.7f} {dev} {l_dev:.7f} (rel {dl:.1e}); "
          f"grad norm cpu {g_cpu:.6f} {dev} {g_dev:.6f} (rel {dg:.1e})")

    # 2. the whole loop on the device, 3. resumed on the CPU
    stream = WorldStreamConfig(world_frames=60, pool=2, uses_per_world=2, val_worlds=2)
    run = Path(tempfile.mkdtemp(prefix="run-", dir=out))  # a fresh run each call: a rerun must not meet the last one's last.pt
    loop = TrainConfig(arch="gru3dilconv_48", seq_len=20, shown=10, hidden=10, batch=2, steps=4, val_every=2,
                       checkpoint_every=2, device=str(dev), progress=False)
    t = time.perf_counter()
    r = train(stream, run, loop)
    vals = [row["val_f1"] for row in r.history if "val_f1" in row]
    loop_ok = r.step == 4 and len(vals) == 2 and (run / "best.pt").exists()
    ok &= loop_ok
    print(f"{'ok' if loop_ok else 'FAIL'}: {r.step} steps on {dev} in {time.perf_counter() - t:.1f} s, "
          f"{len(vals)} validations (F1 {', '.join(f'{v:.3f}' for v in vals)}), {r.frames_seen} frames")
    try:
        step = train(stream, run, replace(loop, steps=6, device="cpu"), resume=True).step
        resumed = step == 6
        print(f"{'ok' if resumed else 'FAIL'}: the device's last.pt resumed on the CPU to step {step} (of 6)")
    except Exception as e:  # noqa: BLE001 - the message is the result
        resumed = False
        print(f"FAIL: resuming the device's last.pt on the CPU: {type(e).__name__}: {e}")
    ok &= resumed
    print("all checks passed" if ok else "a check FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
