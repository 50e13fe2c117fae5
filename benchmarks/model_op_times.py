"""CPU time of every aten operator in one GGEV forward, by operator and by (operator, input shapes).

Each operator call is timed with ``time.thread_time()`` inside a ``TorchDispatchMode`` (1 thread by
default, where the calling thread's CPU time is the operator's): the figures are CPU-seconds, so a
loaded machine inflates them far less than wall clock. Use it to find what to attack; on this CPU
``torch.profiler`` attributed 10-30x the real time to some element-wise operators of the GRU loop
(a sigmoid of 5.8M values: 54-107 ms in the profile, 3.3 ms by thread time in the same forward).
The per-call Python overhead (a few microseconds) is inside the total, not in the operators.

Usage::

    OMP_NUM_THREADS=1 python benchmarks/model_op_times.py --mode fast --height 384 --width 1248
    OMP_NUM_THREADS=1 python benchmarks/model_op_times.py --mode faithful --top 30
"""

from __future__ import annotations

import argparse
import collections
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--mode", default="fast", choices=("fast", "faithful"))
    parser.add_argument("--encoder", default="vits", choices=("vits", "vitb", "vitl"))
    parser.add_argument("--height", type=int, default=384)
    parser.add_argument("--width", type=int, default=1248)
    parser.add_argument("--iters", type=int, default=8)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1: the times are each call's CPU time)")
    parser.add_argument("--top", type=int, default=25, help="rows of the (operator, shapes) table")
    args = parser.parse_args(argv)

    import torch
    from torch.utils._python_dispatch import TorchDispatchMode

    import ggev
    from ggev.testing import reference_state_dict
    from ggev_eval.timing import textured_pair

    torch.set_num_threads(args.threads)
    model = ggev.load(reference_state_dict(args.encoder))
    if args.mode == "fast":
        model.deploy()
    left, right = textured_pair(args.height, args.width)
    calls: dict[tuple, list] = collections.defaultdict(lambda: [0.0, 0])

    class OperatorClock(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            start = time.thread_time()
            out = func(*args, **(kwargs or {}))
            elapsed = time.thread_time() - start
            shapes = tuple(tuple(a.shape) for a in args if isinstance(a, torch.Tensor))[:2]
            entry = calls[(func.overloadpacket.__name__, shapes)]
            entry[0] += elapsed
            entry[1] += 1
            return out

    with torch.no_grad():
        ggev.predict(model, left, right, iters=args.iters)  # warm-up
        start = time.thread_time()
        with OperatorClock():
            ggev.predict(model, left, right, iters=args.iters)
        total = time.thread_time() - start
    by_operator: dict[str, float] = collections.defaultdict(float)
    for (name, _), (seconds, _) in calls.items():
        by_operator[name] += seconds
    timed = sum(by_operator.values())
    print(f"GGEV {args.encoder} {args.mode} 1x3x{args.height}x{args.width}, iters {args.iters}, {args.threads} thread(s): "
          f"{total:.3f} CPU-s of the calling thread, {timed:.3f} s in operators")
    print(f"{'operator':<34} {'CPU s':>8} {'share':>7}")
    for name, seconds in sorted(by_operator.items(), key=lambda item: -item[1])[:15]:
        print(f"{name:<34} {seconds:>8.3f} {100 * seconds / timed:>6.1f}%")
    print(f"\n{'CPU s':>8} {'calls':>5}  operator and input shapes")
    for (name, shapes), (seconds, count) in sorted(calls.items(), key=lambda item: -item[1][0])[: args.top]:
        print(f"{seconds:>8.3f} {count:>5}  {name} {shapes}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
