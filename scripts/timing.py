"""What the PyTorch timing twins share (`plan_reference.py`, `decoder_reference.py`): their
common command-line options and the timed loop."""
import statistics
import sys
import time


def add_timing_arguments(parser):
    """`--threads`, `--steps`, `--warmup` and `--attn`."""
    parser.add_argument("--threads", type=int, default=0, help="torch.set_num_threads (0: torch's default)")
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--attn", choices=["sdpa", "eager"], default="sdpa", help="transformers' attention")


def time_steps(step, warmup, steps):
    """Runs `step()` `warmup + steps` times (progress on stderr); returns the last result and the
    median and minimum seconds of the timed steps."""
    times, result = [], None
    for i in range(warmup + steps):
        start = time.perf_counter()
        result = step()
        elapsed = time.perf_counter() - start
        if i >= warmup:
            times.append(elapsed)
        print(f"step {i}{' (warm-up)' if i < warmup else ''}: {1000 * elapsed:.2f} ms", file=sys.stderr)
    return result, statistics.median(times), min(times)
