"""Latency and peak memory of the faithful and the fast (``deploy()``) GGEV, and RT-IGEV, as ratios.

Each mode runs in a fresh subprocess (so neither inherits the other's allocator state or oneDNN
caches): build GGEV with the reference weights (or ``--checkpoint``), optionally ``deploy()``, one
warm-up forward, then ``--runs`` timed forwards of ``ggev.predict`` on a fixed textured
1x3x384x1248 pair (the design's timing input), iters 8. Latency is the median (and IQR) of the
timed runs; CUDA is synchronised around each run. Peak memory is the process's peak resident set
size during the timed runs (Linux ``VmHWM``, reset through ``/proc/self/clear_refs`` after loading,
so weight construction does not count; the weights themselves do) or, on CUDA, the peak allocated
device memory. ``--rounds R`` alternates the modes R times and pools the runs, which steadies the
figures on a shared machine. The fast mode is checked against the faithful one on the same input.
The "CPU s" column is the median process CPU time per run (all threads, user + system), which a
shared machine inflates far less than wall clock (with 2 threads it includes OpenMP's spin-waiting).
The textured pair and the peak-memory readings are ``ggev_eval.timing``'s (what ``ggev-eval time`` uses).

``--network rtigev`` times RT-IGEV (:mod:`rtigev`, reference weights or ``--checkpoint``) instead;
``--network ggev,rtigev`` times both in the same run, every row's ratio against the first row (GGEV
faithful). RT-IGEV has no fast form, so only its ``faithful`` and ``faithful-bf16`` modes exist; the
max|d| column compares each row with the first row of the same network.

Usage::

    python benchmarks/model_speed.py                          # CPU, fp32, faithful vs fast
    python benchmarks/model_speed.py --rounds 3 --runs 3 --json speed.json
    python benchmarks/model_speed.py --device cuda --precision fp16
    python benchmarks/model_speed.py --modes faithful,fast,fast-bf16   # add bf16 autocast (CPU/CUDA)
    python benchmarks/model_speed.py --network rtigev --modes faithful,faithful-bf16
    python benchmarks/model_speed.py --network ggev,rtigev --modes faithful,fast   # both, ratios vs GGEV
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

#: mode name -> (deploy() options or None for the faithful form, precision override or None for --precision)
MODES = {
    "faithful": (None, None),
    "fast": ({}, None),
    "fast-bf16": ({}, "bf16"),
    "fast-fp16": ({}, "fp16"),
    "faithful-bf16": (None, "bf16"),
    # the fast form with glibc's malloc left as it is (ggev.heap): the allocator policy's share
    "fast-no-retain-heap": ({"retain_heap": False}, None),
}
NETWORKS = ("ggev", "rtigev")
#: Modes each network has (RT-IGEV has no deployed form).
NETWORK_MODES = {"ggev": tuple(MODES), "rtigev": ("faithful", "faithful-bf16")}


def worker(args: argparse.Namespace) -> dict:
    """Time one mode in this process; returns the figures (and writes the output for the parity check)."""
    import torch

    import ggev
    from ggev_eval.timing import peak_rss_bytes, reset_peak_rss, textured_pair

    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    deploy, precision = MODES[args.mode]
    precision = precision or args.precision
    if args.network == "rtigev":
        import rtigev
        from rtigev.testing import reference_state_dict as rtigev_reference

        model = rtigev.load(args.checkpoint or rtigev_reference(), device=device)
    elif args.checkpoint:
        model = ggev.load(args.checkpoint, device=device)
    else:
        from ggev.testing import reference_state_dict

        model = ggev.load(reference_state_dict(args.encoder), device=device)
    if deploy is not None:
        model.deploy(**deploy)
    left, right = textured_pair(args.height, args.width)
    left, right = left.to(device), right.to(device)

    cpu_times = []

    def run():
        if device.type == "cuda":
            torch.cuda.synchronize()
        start, cpu_start = time.perf_counter(), time.process_time()
        out = ggev.predict(model, left, right, iters=args.iters, precision=precision)
        if device.type == "cuda":
            torch.cuda.synchronize()
        cpu_times.append(time.process_time() - cpu_start)
        return time.perf_counter() - start, out

    for _ in range(args.warmup):
        run()
    import gc

    gc.collect()
    reset = reset_peak_rss()
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    times = []
    del cpu_times[:]
    for _ in range(args.runs):
        elapsed, output = run()
        times.append(elapsed)
    figures = {
        "network": args.network,
        "mode": args.mode,
        "precision": precision,
        "times_s": times,
        # the process's CPU time per run (all threads, user + system): steadier than wall on a shared machine
        "cpu_times_s": cpu_times,
        "peak_rss_bytes": peak_rss_bytes(),
        "peak_rss_reset": reset,
        "threads": torch.get_num_threads(),
    }
    if device.type == "cuda":
        figures["peak_cuda_bytes"] = torch.cuda.max_memory_allocated()
        figures["device_name"] = torch.cuda.get_device_name(device)
    if args.output:
        torch.save(output.cpu(), args.output)
    return figures


def _quartiles(values: list[float]) -> tuple[float, float, float]:
    if len(values) < 2:
        return values[0], values[0], values[0]
    q1, median, q3 = statistics.quantiles(values, n=4, method="inclusive")
    return q1, median, q3


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--device", default="cpu", help="cpu | cuda")
    parser.add_argument("--precision", default="fp32", choices=("fp32", "fp16", "bf16"))
    parser.add_argument("--network", default="ggev",
                        help=f"comma-separated networks, from {', '.join(NETWORKS)} (default ggev)")
    parser.add_argument("--modes", default=None,
                        help=f"comma-separated, from {', '.join(MODES)} (default faithful,fast; rtigev: faithful)")
    parser.add_argument("--encoder", default="vits", choices=("vits", "vitb", "vitl"))
    parser.add_argument("--checkpoint", default=None,
                        help="a .pth to load instead of the reference weights (one --network only)")
    parser.add_argument("--height", type=int, default=384)
    parser.add_argument("--width", type=int, default=1248)
    parser.add_argument("--iters", type=int, default=8)
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--runs", type=int, default=5, help="timed forwards per mode and round")
    parser.add_argument("--rounds", type=int, default=1, help="alternate the modes this many times, pooling the runs")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures here")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--mode", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--output", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)

    if args.worker:
        print(json.dumps(worker(args)))
        return 0

    networks = [n.strip() for n in args.network.split(",") if n.strip()]
    if not networks or any(n not in NETWORKS for n in networks):
        parser.error(f"--network {args.network!r}: choose from {', '.join(NETWORKS)} (comma-separated)")
    if args.checkpoint and len(networks) > 1:
        parser.error("--checkpoint applies to one --network; time several networks with their reference weights")
    requested = [m.strip() for m in (args.modes or "faithful,fast").split(",") if m.strip()]
    unknown = [m for m in requested if m not in MODES]
    if unknown:
        parser.error(f"unknown mode(s) {unknown}; choose from {sorted(MODES)}")
    # a row is "<network> <mode>" (just "<mode>" when one network is timed, as before)
    rows = [(n, m) for n in networks for m in requested if m in NETWORK_MODES[n]]
    if args.modes and len(networks) == 1 and len(rows) < len(requested):
        parser.error(f"--network {networks[0]} has the modes {', '.join(NETWORK_MODES[networks[0]])} only")
    if not rows:
        parser.error(f"no mode of {requested} exists for {', '.join(networks)}")
    label = {row: (row[1] if len(networks) == 1 else f"{row[0]} {row[1]}") for row in rows}
    modes = [label[row] for row in rows]
    pooled: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as scratch:
        for round_index in range(args.rounds):
            for (network, mode_name), mode in zip(rows, modes):
                output = os.path.join(scratch, f"{network}-{mode_name}.pt")
                command = [sys.executable, __file__, "--worker", "--network", network, "--mode", mode_name,
                           "--output", output]
                for name in ("device", "precision", "encoder", "height", "width", "iters", "warmup", "runs", "threads"):
                    command += [f"--{name}", str(getattr(args, name))]
                if args.checkpoint:
                    command += ["--checkpoint", args.checkpoint]
                result = subprocess.run(command, capture_output=True, text=True)
                if result.returncode:
                    sys.stderr.write(result.stderr)
                    raise SystemExit(f"{mode}: worker failed (exit {result.returncode})")
                figures = json.loads(result.stdout.strip().splitlines()[-1])
                entry = pooled.setdefault(mode, dict(figures, times_s=[], cpu_times_s=[], peak_rss_bytes=0, peak_cuda_bytes=0))
                entry["times_s"] += figures["times_s"]
                entry["cpu_times_s"] += figures["cpu_times_s"]
                entry["peak_rss_bytes"] = max(entry["peak_rss_bytes"], figures["peak_rss_bytes"])
                entry["peak_cuda_bytes"] = max(entry["peak_cuda_bytes"], figures.get("peak_cuda_bytes", 0))
                print(f"round {round_index + 1}/{args.rounds} {mode}: " + ", ".join(f"{t:.2f}" for t in figures["times_s"]) + " s", flush=True)
        import torch

        outputs = {label[row]: torch.load(os.path.join(scratch, f"{row[0]}-{row[1]}.pt")) for row in rows}
    base = modes[0]
    for row, mode in zip(rows, modes):
        q1, median, q3 = _quartiles(pooled[mode]["times_s"])
        pooled[mode].update(median_s=median, iqr_s=q3 - q1, median_cpu_s=statistics.median(pooled[mode]["cpu_times_s"]))
        same = label[next(r for r in rows if r[0] == row[0])]  # the first row of this network
        diff = (outputs[mode] - outputs[same]).abs()
        pooled[mode]["parity_base"] = same
        pooled[mode]["max_abs_diff_vs_" + same] = float(diff.max())
        pooled[mode]["mean_abs_diff_vs_" + same] = float(diff.mean())

    memory_key = "peak_cuda_bytes" if args.device.startswith("cuda") else "peak_rss_bytes"
    memory_label = "peak CUDA alloc" if args.device.startswith("cuda") else "peak RSS"
    print()
    title = ", ".join("GGEV " + args.encoder if n == "ggev" else "RT-IGEV" for n in networks)
    print(
        f"{title}, 1x3x{args.height}x{args.width}, iters {args.iters}, device {args.device}, "
        f"torch {torch.__version__}, {pooled[base]['threads']} threads, {platform.processor() or platform.machine()}"
    )
    width = max(14, *(len(m) + 1 for m in modes))
    print(f"{'mode':<{width}} {'precision':<9} {'median s':>9} {'IQR s':>7} {'CPU s':>7} {memory_label + ' GiB':>18} {'speed-up':>9} {'memory':>7} {'max|d| px':>10}")
    for mode in modes:
        f = pooled[mode]
        speedup = pooled[base]["median_s"] / f["median_s"]
        memory = f[memory_key] / pooled[base][memory_key] if pooled[base][memory_key] else float("nan")
        print(
            f"{mode:<{width}} {f['precision']:<9} {f['median_s']:>9.3f} {f['iqr_s']:>7.3f} {f['median_cpu_s']:>7.2f} {f[memory_key] / 2**30:>18.3f} "
            f"{speedup:>8.2f}x {memory:>6.2f}x {f['max_abs_diff_vs_' + f['parity_base']]:>10.2e}"
        )
    if not pooled[base].get("peak_rss_reset", True) and memory_key == "peak_rss_bytes":
        print("note: /proc/self/clear_refs was not writable, so peak RSS includes model construction")
    if args.json:
        summary = {
            "config": {k: getattr(args, k) for k in ("network", "device", "precision", "encoder", "height", "width", "iters", "warmup", "runs", "rounds", "threads")},
            "torch": torch.__version__,
            "python": platform.python_version(),
            "machine": platform.machine(),
            "modes": pooled,
        }
        args.json.write_text(json.dumps(summary, indent=2))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
