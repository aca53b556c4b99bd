"""What running training points through Ray costs (issue 26), on this machine:

1. Ray's start-up (a local head node, as the sweep starts it);
2. one point through a sweep against the same training through `ar3n train` directly
   (goal: under 5 % for a 60 s point);
3. two points at once on two CPUs against one at a time (goal: at least 1.8× the throughput).

    python3 python/bench/sweep_overhead.py [--steps 100000] [--ar3n target/release/ar3n]

Needs `pip install ./python[sweep]` (a release build of the binding) and a release `ar3n`.
Each sweep is a real one (python -m ar3n_gym.sweep's code), ASHA off, no best-point
re-evaluation; the point's training is the same seed and settings as the direct run.
"""

import argparse
import json
import os
import subprocess
import tempfile
import time
from pathlib import Path

from ar3n_gym import sweep

REPO = Path(__file__).resolve().parents[2]


def spec_file(d, steps, seeds, concurrent):
    p = Path(d, f"spec-{len(seeds)}-{concurrent}.toml")
    p.write_text(f"""
[base]
steps = {steps}
[space]
seed = {{ grid = {json.dumps(seeds)} }}
[budget]
cpus_per_point = 1
max_concurrent = {concurrent}
[early_stopping]
asha = false
[best]
keep = 0
""")
    return p


def run_sweep(d, steps, seeds, concurrent):
    spec = sweep.load_spec(spec_file(d, steps, seeds, concurrent))
    out = Path(d, f"out-{len(seeds)}-{concurrent}")
    s = sweep.run(spec, out)
    assert s["done"] == len(seeds), s
    rows = [json.loads(l) for l in (out / "points.jsonl").read_text().splitlines()]
    return s, rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--ar3n", default=str(REPO / "target/release/ar3n"))
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        t0 = time.monotonic()
        subprocess.run([a.ar3n, "train", "--out", str(Path(d, "direct.onnx")), "--steps",
                        str(a.steps), "--seed", "1"], check=True, capture_output=True)
        direct = time.monotonic() - t0
        one, rows = run_sweep(d, a.steps, [1], 1)
        seq, _ = run_sweep(d, a.steps // 2, [1, 2], 1)
        par, _ = run_sweep(d, a.steps // 2, [1, 2], 2)
    print(f"cpus {os.cpu_count()}, {a.steps} steps a point (the pair: {a.steps // 2} each)")
    print("| what | s |")
    print("| --- | --- |")
    print(f"| `ar3n train` directly (process start to its files written) | {direct:.1f} |")
    print(f"| the same point through a sweep, Tune's fit() | {one['sweep_s']:.1f} |")
    print(f"| — inside the worker: ar3n_gym.train (the trainer, export, final evaluation) | "
          f"{rows[0]['wall_s']:.1f} |")
    print(f"| Ray's start-up (local head node), each sweep | "
          f"{one['ray_startup_s']:.1f}, {seq['ray_startup_s']:.1f}, {par['ray_startup_s']:.1f} |")
    print(f"| two points, one at a time | {seq['sweep_s']:.1f} |")
    print(f"| two points at once | {par['sweep_s']:.1f} |")
    print(f"overhead of a point through Ray: {100 * (one['sweep_s'] / direct - 1):+.1f} % "
          f"(with Ray's start-up: {100 * ((one['sweep_s'] + one['ray_startup_s']) / direct - 1):+.1f} %)")
    print(f"two at once against one at a time: {seq['sweep_s'] / par['sweep_s']:.2f}× the throughput")


if __name__ == "__main__":
    main()
