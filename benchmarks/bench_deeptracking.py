"""Speed of the learned trackers on this CPU: one filter step, its floor, bf16, training throughput.

    python benchmarks/bench_deeptracking.py [--threads 2] [--rounds 5] [--steps 200]

Prints, for gru3dilconvbias_48 at 101 x 101, batch 1:

* the step time (median over rounds of the per-round median; the variants step in turn) of: the plain eager model
  (NCHW), eager channels-last, the fast path of the filter (:mod:`deeptracking.fast`) in float32
  (with its fused C kernels, and its earlier forms: elementwise work in torch ops, and concatenating
  inputs and states), the fast path in bfloat16, and the filter's full ``step`` (numpy in, probabilities out);
* a large float32 matmul measured in the same run (GFLOP/s), the step's FLOPs, the floor
  FLOPs / matmul rate, and the ratio of the fast float32 step to that floor;
* F1 (threshold 0.5, visible cells of blanked frames) of float32 vs bfloat16 streaming on a toy
  disc sequence after a short training (or on ``--checkpoint`` / ``--sequence``);
* training throughput in frames/s (4 x 20-frame windows, full BPTT, Adam) of gru3dilconv_48 and
  gru3dilconvbias_48: the reference autograd path, the compiled step (:mod:`deeptracking.accel`),
  the fused one (:mod:`deeptracking.fused`; in bf16 the path ``train --bf16`` takes), bf16 (marked where the CPU only emulates it), and on
  random ``--crop`` crops (frames = scored cells / 10,201), against the float32 and bf16 matmul
  roofs of the same run, with the CPU's features (``--only-train``: this part alone).

The development machine's two cores are shared with other jobs; say so when recording figures.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch


def conv_flops(model, shape) -> float:
    """FLOPs (2 x multiply-adds) of one step's convolutions at grid ``shape``."""
    H, W = shape
    total = 0
    for m in model.modules():
        if isinstance(m, torch.nn.Conv2d):
            k = m.kernel_size[0] * m.kernel_size[1]
            total += 2 * m.in_channels * m.out_channels * k * H * W
    return float(total)


def matmul_gflops(n: int = 2048, reps: int = 15) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        a @ b
        ts.append(time.perf_counter() - t)
    return 2 * n**3 / min(ts) / 1e9  # best: the rate the cores reach when not disturbed


def time_steps_interleaved(variants: dict, steps: int, block: int = 20) -> dict:
    """Median seconds per step of each variant, run in turns of ``block`` steps (a turn of each,
    then the next), so that a burst of load from elsewhere on the machine hits every variant alike
    while each turn still runs with its own weights and buffers warm in the cache."""
    states = {name: mk() for name, (fn, mk, x) in variants.items()}
    ts = {name: [] for name in variants}
    with torch.inference_mode():
        for _ in range(max(1, steps // block)):
            for name, (fn, mk, x) in variants.items():
                for i in range(block):
                    t = time.perf_counter()
                    _, states[name] = fn(x, states[name])
                    if i >= 2:  # the first steps of a turn refill the cache
                        ts[name].append(time.perf_counter() - t)
    return {name: statistics.median(v) for name, v in ts.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--train-steps", type=int, default=60, help="short training for the bf16 F1 check")
    ap.add_argument("--throughput-steps", type=int, default=3)
    ap.add_argument("--checkpoint", type=Path, default=None)
    ap.add_argument("--sequence", type=Path, default=None)
    ap.add_argument("--crop", type=int, default=64, help="crop edge (cells) of the cropped training variants")
    ap.add_argument("--crop-margin", type=int, default=8)
    ap.add_argument("--only-train", action="store_true", help="training throughput only (toy sequence)")
    ap.add_argument("--only-step", action="store_true", help="step times only (no F1 check, no training throughput)")
    ap.add_argument("--train-variants", default=None,
                    help="comma-separated substrings: time only the training variants whose name contains one (e.g. 'bf16,float32 reference')")
    ap.add_argument("--bf16", choices=["auto", "on", "off"], default="auto",
                    help="time the bf16 variants: auto = where bf16 is native or emulated at >= 1/8 of the float32 rate")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    with_bf16 = measure_bf16(args.bf16)

    from deeptracking.fast import FastGRUStep
    from deeptracking.filter import DeepTrackingFilter
    from deeptracking.models import build_model, init_state
    from trackcmp.geometry import GridGeometry

    geom = GridGeometry.static_default()
    if args.only_train:
        from trackcmp.simulate.discs import write_discs_sequence
        from trackcmp.sequence import Sequence

        tmp = Path(tempfile.mkdtemp(prefix="bench_dt_"))
        seq = Sequence(args.sequence or write_discs_sequence(tmp / "discs.tcseq", geom, frames=240, discs=8, radius_m=1.0, speed_mps=3.0, seed=3))
        train_throughput(seq, args.throughput_steps, max(matmul_gflops() for _ in range(3)),
                         max(bf16_matmul_gflops() for _ in range(3)) if with_bf16 else None, args.crop, args.crop_margin,
                         args.train_variants)
        return
    torch.manual_seed(0)
    model = build_model("gru3dilconvbias_48", geom.shape).eval()
    with torch.no_grad():  # non-zero static memory so that its additions are not optimised away
        for n, p in model.named_parameters():
            if n.endswith("_map"):
                p.normal_(0, 0.1)
    cl = torch.channels_last
    rng = np.random.default_rng(0)
    frame = (rng.random((2, 101, 101)) < 0.3).astype(np.uint8)
    frame[1] &= frame[0]
    x_nchw = torch.from_numpy(frame[None].astype(np.float32))
    x_cl = x_nchw.contiguous(memory_format=cl)
    model_cl = build_model("gru3dilconvbias_48", geom.shape).eval()
    model_cl.load_state_dict(model.state_dict())
    model_cl = model_cl.to(memory_format=cl)
    fast32 = FastGRUStep(model_cl)  # with the fused C kernels where they build
    fast32_torch = FastGRUStep(model_cl, kernels=False)
    if fast32.kernels is None:
        from deeptracking import ckernels

        print(f"C kernels unavailable ({ckernels.unavailable_reason()}): 'fast float32' is the torch path")
    fast16 = FastGRUStep(model_cl, dtype=torch.bfloat16) if with_bf16 else None  # the bf16 C kernels where they run
    fast16_torch = FastGRUStep(model_cl, dtype=torch.bfloat16, kernels=False) if with_bf16 else None
    if fast16 is not None and fast16.kernels is None:
        print("bf16 C kernels unavailable (no AVX512-BF16 target): 'fast bfloat16' is the torch path")
    filt = DeepTrackingFilter(model_cl, geom)
    filt16 = DeepTrackingFilter(model_cl, geom, bf16=True) if with_bf16 else None

    def filter_step(x, st):
        return filt.step(frame), st

    def filter_step16(x, st):
        return filt16.step(frame), st

    variants = {
        "eager NCHW": (model.step, lambda: init_state(model, 1), x_nchw),
        "eager channels-last": (model_cl.step, lambda: init_state(model_cl, 1, memory_format=cl), x_cl),
        "fast float32, concat": (fast32._step_concat, lambda: init_state(model_cl, 1, memory_format=cl), x_cl),
        "fast float32, torch ew": (fast32_torch, lambda: init_state(model_cl, 1, memory_format=cl), x_cl),
        "fast float32": (fast32, lambda: init_state(model_cl, 1, memory_format=cl), x_cl),
        "fast bfloat16, torch ew": (fast16_torch, lambda: init_state(model_cl, 1, memory_format=cl), x_cl),
        "fast bfloat16": (fast16, lambda: init_state(model_cl, 1, memory_format=cl), x_cl),
        "filter.step float32": (filter_step, lambda: (filt.reset(geom), None)[1], None),
        "filter.step bfloat16": (filter_step16, lambda: (filt16.reset(geom), None)[1], None),
    }
    if not with_bf16:
        for name in ("fast bfloat16, torch ew", "fast bfloat16", "filter.step bfloat16"):
            del variants[name]
    per = {k: [] for k in variants}
    rates, rates16 = [], []
    for _ in range(args.rounds):
        rates.append(matmul_gflops())
        if with_bf16:
            rates16.append(bf16_matmul_gflops())
        for name, t in time_steps_interleaved(variants, args.steps).items():
            per[name].append(t)
    flops = conv_flops(model, geom.shape)
    rate = max(rates)
    floor_ms = flops / (rate * 1e9) * 1e3
    print(f"threads {args.threads}; rounds {args.rounds} x {args.steps} steps; gru3dilconvbias_48 at 101 x 101, batch 1")
    from deeptracking.accel import cpu_features, native_bf16

    print(f"CPU {cpu_features()}: bf16 {'native' if native_bf16('cpu') else 'EMULATED (no AMX / AVX512-BF16; the filter runs float32 when asked for bf16)'}")
    print(f"float32 matmul 2048^3: best {rate:.0f} GFLOP/s (rounds: {', '.join(f'{r:.0f}' for r in rates)})")
    floor16_ms = flops / (max(rates16) * 1e9) * 1e3 if rates16 else float("nan")
    if rates16:
        print(f"bf16 matmul 2048^3: best {max(rates16):.0f} GFLOP/s -> bf16 floor {floor16_ms:.2f} ms")
    print(f"step FLOPs {flops / 1e9:.3f} GFLOP -> floor {floor_ms:.2f} ms")
    for name, ts in per.items():
        med = statistics.median(ts) * 1e3
        extra = f"  ratio to bf16 floor {med / floor16_ms:5.2f}" if "bfloat16" in name else ""
        print(f"  {name:<22} median {med:6.2f} ms  best round {min(ts) * 1e3:6.2f} ms  ratio to floor {med / floor_ms:4.2f}{extra}")
    if "fast bfloat16" in per:  # issue 41's target: the bf16 step at most 0.5x the float32 one
        r16 = statistics.median(per["fast bfloat16"]) / statistics.median(per["fast float32"])
        rf = statistics.median(per["filter.step bfloat16"]) / statistics.median(per["filter.step float32"])
        print(f"bf16 / float32: fast step {r16:.2f}x, filter.step {rf:.2f}x (target <= 0.5x)")

    if args.only_step:
        return

    # bf16 vs float32 F1, streaming the filter over blanked frames
    from trackcmp.simulate.discs import write_discs_sequence
    from deeptracking.config import TrainConfig
    from deeptracking.train import train
    from trackcmp.metrics import batch_confusion, f1_from_counts
    from trackcmp.sequence import Sequence

    tmp = Path(tempfile.mkdtemp(prefix="bench_dt_"))
    seq_path = args.sequence or write_discs_sequence(tmp / "discs.tcseq", geom, frames=240, discs=8, radius_m=1.0, speed_mps=3.0, seed=3)
    if args.checkpoint is None:
        cfg = TrainConfig(arch="gru3dilconvbias_48", seq_len=20, shown=10, hidden=10, batch=2, steps=args.train_steps,
                          lr=3e-3, val_every=10**6, checkpoint_every=10**6, progress=False)
        t = time.perf_counter()
        train(seq_path, tmp / "run", cfg)
        print(f"short training for the bf16 check: {args.train_steps} steps in {time.perf_counter() - t:.0f} s")
        ckpt = tmp / "run" / "last.pt"
    else:
        ckpt = args.checkpoint
    seq = Sequence(seq_path)
    f1 = {}
    for bf16 in (False, True):
        tr = DeepTrackingFilter.from_checkpoint(ckpt, bf16=bf16)
        counts = np.zeros(4, np.int64)
        for s in range(0, seq.frames - 20 + 1, 20):
            w = seq.window(s, 20)
            tr.reset(seq.geometry)
            for t in range(20):
                p = tr.step(w.grids[t] if t < 10 else None, w.egomotion[t])
                if t >= 10:
                    counts += batch_confusion(p, w.grids[t, 1], w.grids[t, 0])
        f1[bf16] = float(f1_from_counts(counts))
    print(f"F1 on blanked frames: float32 {f1[False]:.4f}  bfloat16 {f1[True]:.4f}  difference {abs(f1[True] - f1[False]):.4f}")

    # training throughput
    train_throughput(seq, args.throughput_steps, rate, bf16_matmul_gflops() if with_bf16 else None, args.crop, args.crop_margin,
                     args.train_variants)


def measure_bf16(choice: str) -> bool:
    """Whether to time the bf16 variants.  Where this CPU only emulates bf16, its speed ranges from
    a quarter of float32 (AVX-512, 2026-12-16) to a fortieth (an AVX2-only EPYC, 2026-12-17, where
    the 2048^3 bf16 matmul alone took over a minute a repetition): "auto" probes a 512^3 matmul in
    both precisions and leaves bf16 out, saying why, when it is under 1/8 of float32."""
    from deeptracking.accel import native_bf16

    if choice != "auto":
        return choice == "on"
    if native_bf16("cpu"):
        return True
    f32, b16 = matmul_gflops(512, 3), bf16_matmul_gflops(512, 3)
    if b16 >= f32 / 8:
        return True
    print(f"bf16 variants left out: bf16 is emulated here at {b16:.1f} GFLOP/s against float32 {f32:.0f} "
          f"(512^3 matmul; --bf16 on times them anyway)")
    return False


def bf16_matmul_gflops(n: int = 2048, reps: int = 15) -> float:
    a, b = torch.randn(n, n).bfloat16(), torch.randn(n, n).bfloat16()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        a @ b
        ts.append(time.perf_counter() - t)
    return 2 * n**3 / min(ts) / 1e9


def train_throughput(seq, rounds: int, f32_gflops: float, bf16_gflops: float | None, crop: int, margin: int,
                     only: str | None = None) -> None:
    """Frames/s of one optimiser step (Adam, full BPTT over 4 x 20-frame windows), each variant once per
    round in turn; with crops, frames = scored cells / grid cells.  Roof = 3 x forward FLOPs per frame at
    the float32 / bf16 matmul rate of this run; subnormals flushed and freed heap memory reused, as training
    sets the process (deeptracking.accel).  Variants: the reference autograd path, the compiled step
    (:mod:`deeptracking.accel`, compiled before the rounds), the fused step (:mod:`deeptracking.fused`),
    bf16 with bf16 inputs and state (forced where the CPU only emulates bf16, and marked so; left out
    where ``bf16_gflops`` is None; "bf16 fused" is what ``train --bf16`` runs), crops; ``only``: comma-separated
    substrings, the variants whose names contain one."""
    import os
    import warnings

    from deeptracking.accel import FORCE_BF16_ENV, cpu_features, flush_denormals, native_bf16, reuse_freed_memory
    from deeptracking.crops import crop_batch, draw_offsets, scored_fraction
    from deeptracking.models import build_model
    from deeptracking.recurrence import Unrolled
    from deeptracking.batches import make_batch
    from deeptracking.config import TrainConfig
    from deeptracking.loss import training_loss

    os.environ[FORCE_BF16_ENV] = "1"  # measure bf16 also where it is emulated (marked below)
    flush_denormals()  # as training does (deeptracking.train): these are training steps
    reuse_freed_memory()
    geom = seq.geometry
    cfg = TrainConfig(seq_len=20, shown=10, hidden=10, batch=4)
    full = make_batch(seq, [0, 20, 40, 60], cfg, 10, 10, torch.device("cpu"))
    n_crops = max(1, round(4 * geom.rows * geom.cols / crop**2))  # about the full batch's cells computed
    rng = np.random.default_rng(0)
    starts = rng.integers(0, seq.frames - 20, size=n_crops)
    offsets = draw_offsets(rng, n_crops, geom.shape, crop)
    cropped = crop_batch(make_batch(seq, starts, cfg, 10, 10, torch.device("cpu")), offsets, crop, margin)
    crop_frames = 20 * n_crops * scored_fraction(crop, geom.shape, margin, offsets)
    plans = [  # (arch, precision, path, crop)
        ("gru3dilconv_48", "float32", "reference", False),
        ("gru3dilconv_48", "float32", "compiled", False),
        ("gru3dilconv_48", "float32", "fused", False),
        ("gru3dilconv_48", "bf16", "reference", False),
        ("gru3dilconv_48", "bf16", "compiled", False),
        ("gru3dilconv_48", "bf16", "fused", False),  # what train --bf16 runs (TrainConfig.use_fused)
        ("gru3dilconv_48", "float32", "compiled", True),
        ("gru3dilconvbias_48", "float32", "reference", False),
        ("gru3dilconvbias_48", "float32", "compiled", False),
    ]
    if bf16_gflops is None:
        plans = [p for p in plans if p[1] != "bf16"]
    variants = {}
    for arch, precision, path, use_crop in plans:
        name = f"{arch} {precision} {path}" + (f" crop {crop}" if use_crop else "")
        if only and not any(part.strip() in name for part in only.split(",")):
            continue
        torch.manual_seed(0)
        model = build_model(arch, geom.shape)
        net = Unrolled(model, geom, fused=path == "fused", compiled=path == "compiled")
        opt = torch.optim.Adam(model.parameters(), 1e-3)
        c = TrainConfig(seq_len=20, shown=10, hidden=10, bf16=precision == "bf16")
        variants[name] = (net, opt, cropped if use_crop else full, c, crop_frames if use_crop else 80.0)
    fwd_flops = conv_flops(build_model("gru3dilconv_48", geom.shape), geom.shape)

    def one_step(net, opt, b, c):
        loss = training_loss(net, b, c)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    compile_s = {}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        for name, (net, opt, b, c, _) in variants.items():  # warm-up: oneDNN primitives, compilation
            t = time.perf_counter()
            one_step(net, opt, b, c)
            if net.compiled is not None:
                compile_s[name] = time.perf_counter() - t
    for w in caught:
        print(f"  warning: {w.message}")
    ts = {k: [] for k in variants}
    cpu = {k: [] for k in variants}  # process CPU time: what the step costs where other jobs share the cores
    for _ in range(rounds):
        for name, (net, opt, b, c, _) in variants.items():
            t, tc = time.perf_counter(), time.process_time()
            one_step(net, opt, b, c)
            ts[name].append(time.perf_counter() - t)
            cpu[name].append(time.process_time() - tc)
    roof32 = f32_gflops * 1e9 / (3 * fwd_flops)
    roof16 = bf16_gflops * 1e9 / (3 * fwd_flops) if bf16_gflops else float("nan")
    native = native_bf16("cpu")
    print(f"training: CPU {cpu_features()}; bf16 {'native' if native else 'EMULATED (no AMX / AVX512-BF16): --bf16 trains in float32'}")
    print(f"training: 3 x {fwd_flops / 1e9:.3f} GFLOP a frame; roof {roof32:.0f} frames/s float32 ({f32_gflops:.0f} GFLOP/s), "
          + (f"{roof16:.0f} frames/s bf16 ({bf16_gflops:.0f} GFLOP/s)" if bf16_gflops else "bf16 not measured")
          + f"; crops {n_crops} x {crop}^2, margin {margin}, "
          f"{crop_frames / 20 / n_crops:.3f} of a grid scored per crop; first compiled step (compilation) "
          + ", ".join(f"{k} {v:.0f} s" for k, v in compile_s.items()))
    print(f"  (per CPU second: frames / process CPU time, all threads; with --threads 1 what one free core gives)")
    ref = {}
    for name, v in ts.items():
        fr = variants[name][4]
        med, cmed = statistics.median(v), statistics.median(cpu[name])
        roof = roof16 if " bf16 " in name else roof32
        key = tuple(name.split()[:2])
        if " reference" in name and "crop" not in name:
            ref[key] = (med, cmed)
        base = ref.get(key) if "crop" not in name else None
        vs = f"  {base[0] / med:4.2f}x / {base[1] / cmed:4.2f}x reference (wall / CPU)" if base else ""
        print(f"  {name:<44} {med:6.3f} s/batch  {fr / med:6.1f} frames/s  (best {fr / min(v):6.1f})  of roof {fr / med / roof:5.3f}"
              f"  {fr / cmed:6.1f} frames/CPU-s{vs}")


if __name__ == "__main__":
    main()
