"""Interleaved A/B latency of GGEV forms in ONE process: the tool for judging a CPU optimisation on a
loaded machine, where absolute timings are noise but alternating candidates see the same load.

Every variant is built once (reference weights, ``--encoder``), checked against the first one on the
timing pair (max/mean |d| px), then the variants run in turn, ``--rounds`` times: one forward each per
round (after one warm-up each). The figure is, per variant, the median over rounds of its time divided
by the first variant's time in the same round (an alternation), with the median seconds beside it.
For the figures the issue quotes use ``benchmarks/model_speed.py --rounds 3`` on a quiet machine (fresh
process per mode); this script is for choosing what to keep.

Variants (comma-separated ``--variants``; the first is the baseline):

- ``faithful``: the network as loaded;
- ``fast``: ``deploy()`` with its defaults (what ``--fast`` runs);
- ``fast-no-winograd``: ``deploy(winograd=False)`` (the fast form before NNPACK's 3x3 kernels);
- ``fast-channels-last``: ``deploy(channels_last=True)``;
- ``fast-grid-sampler``: ``deploy()`` with the faithful grid_sample geometry lookup put back;
- ``fast-winograd-depth``: ``deploy()`` plus Winograd 3x3 convolutions in the Depth Anything DPT head;
- ``fast-mkl-linear``: ``deploy(onednn_linear=False)`` (the ViT linears by MKL's addmm, as on AVX2 CPUs);
- ``fast-bf16``: ``deploy()`` under bf16 autocast (``ggev.predict(precision="bf16")``).

The fast form's heap policy (:mod:`ggev.heap`) is process-wide: once a deployed variant has run, every
variant of this process (the faithful one too) allocates from the retained heap, so its share is not
visible here; ``benchmarks/model_speed.py --modes fast-no-retain-heap,fast`` (a process per mode) shows it.

Usage::

    OMP_NUM_THREADS=1 python benchmarks/model_cpu_ab.py --height 192 --width 320 --rounds 7 \\
        --variants fast-no-winograd,fast
    python benchmarks/model_cpu_ab.py --threads 2 --height 384 --width 1248 --rounds 5 --variants faithful,fast
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

def _fast(**options):
    return lambda model: model.deploy(**options)


def _fast_then(change):
    def build(model):
        change(model.deploy())
        return model

    return build


def _grid_sampler(model) -> None:
    from ggev.volume import GeometrySampler

    model.geometry_sampler = GeometrySampler


def _winograd_depth(model) -> None:
    from ggev.deploy import use_winograd

    use_winograd(model.depth_anything.depth_head)


#: variant -> (builder of the form from a loaded model, precision)
VARIANTS = {
    "faithful": (lambda model: model, "fp32"),
    "fast": (_fast(), "fp32"),
    "fast-no-winograd": (_fast(winograd=False), "fp32"),
    "fast-channels-last": (_fast(channels_last=True), "fp32"),
    "fast-grid-sampler": (_fast_then(_grid_sampler), "fp32"),
    "fast-winograd-depth": (_fast_then(_winograd_depth), "fp32"),
    "fast-mkl-linear": (_fast(onednn_linear=False), "fp32"),
    "fast-bf16": (_fast(), "bf16"),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--variants", default="fast-no-winograd,fast", help=f"comma-separated, from {', '.join(VARIANTS)}")
    parser.add_argument("--encoder", default="vits", choices=("vits", "vitb", "vitl"))
    parser.add_argument("--height", type=int, default=192)
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--iters", type=int, default=8)
    parser.add_argument("--rounds", type=int, default=7, help="alternations (the ratio is their median)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--clock", default="wall", choices=("wall", "cpu"),
                        help="wall: perf_counter; cpu: the process's CPU time (user + system, all threads), which a "
                             "shared machine inflates far less; with 1 thread it is the forward's own CPU time")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = parser.parse_args(argv)
    names = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = [v for v in names if v not in VARIANTS]
    if len(names) < 2 or unknown:
        parser.error(f"--variants needs two or more of {', '.join(VARIANTS)} (unknown: {unknown})")
    if args.rounds < 1:
        parser.error("--rounds must be at least 1")

    import torch

    import ggev
    from ggev.testing import reference_state_dict
    from ggev_eval.timing import textured_pair

    torch.set_num_threads(args.threads)
    state = reference_state_dict(args.encoder)
    left, right = textured_pair(args.height, args.width)
    models = {}
    for name in names:
        models[name] = VARIANTS[name][0](ggev.load(state))

    clock = time.process_time if args.clock == "cpu" else time.perf_counter

    def forward(name: str) -> tuple[float, torch.Tensor]:
        start = clock()
        out = ggev.predict(models[name], left, right, iters=args.iters, precision=VARIANTS[name][1])
        return clock() - start, out

    outputs = {name: forward(name)[1] for name in names}  # warm-up, and the parity check
    base = names[0]
    times: dict[str, list[float]] = {name: [] for name in names}
    for round_index in range(args.rounds):
        for name in names:
            times[name].append(forward(name)[0])
        print(f"round {round_index + 1}/{args.rounds}: " + ", ".join(f"{n} {times[n][-1]:.2f}s" for n in names), flush=True)
    print(f"\nGGEV {args.encoder} 1x3x{args.height}x{args.width}, iters {args.iters}, {args.threads} thread(s), "
          f"torch {torch.__version__}, {args.rounds} interleaved rounds (in-process), {args.clock} clock")
    print(f"{'variant':<20} {'median s':>9} {'ratio vs ' + base:>22} {'max|d| px':>10} {'mean|d| px':>11}")
    summary = {}
    for name in names:
        ratios = [t / b for t, b in zip(times[name], times[base])]
        diff = (outputs[name] - outputs[base]).abs()
        summary[name] = {"times_s": times[name], "median_s": statistics.median(times[name]),
                         "ratio_median": statistics.median(ratios), "ratios": ratios,
                         "max_abs_diff_px": float(diff.max()), "mean_abs_diff_px": float(diff.mean())}
        f = summary[name]
        print(f"{name:<20} {f['median_s']:>9.3f} {f['ratio_median']:>21.3f}x {f['max_abs_diff_px']:>10.2e} {f['mean_abs_diff_px']:>11.2e}")
    if args.json:
        args.json.write_text(json.dumps({"config": {k: getattr(args, k) for k in vars(args) if k != "json"},
                                         "torch": torch.__version__, "variants": summary}, indent=2))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
