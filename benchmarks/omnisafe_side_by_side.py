"""ppo_lag training throughput beside OmniSafe 0.5.0's PPOLag, at OmniSafe's settings, in the same session.

Both train with 1 env, 10,000-step epochs, 40 update passes of minibatch 64, target KL
0.02, [64, 64] networks and one torch thread. Each side runs as its own process, twice:
`--short` and `--long` env steps; the figure is the marginal rate `(long - short) /
(cpu(long) - cpu(short))` in env steps per CPU-second of the whole process, so start-up
(imports, building the world) drops out and the machine's drift between runs matters less
(the four runs are interleaved). OmniSafe runs in the venv that
`../shared/tools/anchor_setup.sh DIR` builds (Safety-Gymnasium 1.0.0 on MuJoCo 2.3.3).

    python benchmarks/omnisafe_side_by_side.py --anchor /tmp/anchor [--env SafetyPointGoal1-v0]
        [--short 10000 --long 30000] [--out runs/side_by_side]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

OMNISAFE_SCRIPT = """
import sys, torch, omnisafe
torch.set_num_threads(1)
env, steps, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
cfgs = {"seed": 0,
        "train_cfgs": {"total_steps": steps, "vector_env_nums": 1, "parallel": 1, "device": "cpu", "torch_threads": 1},
        "algo_cfgs": {"steps_per_epoch": 10000, "update_iters": 40, "batch_size": 64, "target_kl": 0.02},
        "logger_cfgs": {"use_wandb": False, "use_tensorboard": False, "save_model_freq": 100000, "log_dir": out}}
omnisafe.Agent("PPOLag", env, custom_cfgs=cfgs).learn()
"""


def cpu_seconds(cmd: list[str], log: Path, env: dict | None = None) -> tuple[float, float]:
    """(CPU seconds, wall seconds) of `cmd` run to completion, its output in `log`."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    with open(log, "w") as f:
        subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, check=True, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime), wall


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--anchor", required=True, type=Path, help="the venv of anchor_setup.sh")
    p.add_argument("--env", default="SafetyHalfCheetahVelocity-v1")
    p.add_argument("--short", type=int, default=10_000)
    p.add_argument("--long", type=int, default=30_000)
    p.add_argument("--out", type=Path, default=None, help="where the runs' logs go (default: a temp dir)")
    args = p.parse_args()
    out = args.out or Path(tempfile.mkdtemp())
    out.mkdir(parents=True, exist_ok=True)
    one_thread = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    anchor_env = {k: v for k, v in one_thread.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    results: dict[str, dict[int, tuple[float, float]]] = {"torchrl_safe": {}, "OmniSafe": {}}
    for steps in (args.short, args.long):
        ours = out / f"ours_{steps}"
        results["torchrl_safe"][steps] = cpu_seconds(
            [sys.executable, "-m", "torchrl_safe.cli", "train", "--algo", "ppo_lag", "--env", args.env,
             "--total-steps", str(steps), "--steps-per-epoch", "10000", "--num-envs", "1", "--update-iters", "40",
             "--minibatch-size", "64", "--target-kl", "0.02", "--threads", "1", "--seed", "0",
             "--out", str(ours), "--overwrite", "--no-progress", "--no-plot"], out / f"ours_{steps}.log", one_thread)
        results["OmniSafe"][steps] = cpu_seconds(
            [str(args.anchor / "bin" / "python"), "-c", OMNISAFE_SCRIPT, args.env, str(steps),
             str(out / f"omnisafe_{steps}")], out / f"omnisafe_{steps}.log", anchor_env)
        print(f"{steps} steps: " + ", ".join(f"{k} {v[steps][0]:.1f} CPU-s ({v[steps][1]:.1f} s wall)"
                                             for k, v in results.items()), flush=True)
    rates = {k: (args.long - args.short) / (v[args.long][0] - v[args.short][0]) for k, v in results.items()}
    print(f"\n{args.env}, marginal env steps per CPU-second over {args.short} -> {args.long} steps "
          f"(1 env, 10k-step epochs, 40 x 64, load {os.getloadavg()[0]:.1f})")
    print(f"  {'torchrl_safe':14}{rates['torchrl_safe']:>10.0f}")
    print(f"  {'OmniSafe 0.5.0':14}{rates['OmniSafe']:>10.0f}")
    print(f"  {'ratio':14}{rates['torchrl_safe'] / rates['OmniSafe']:>10.2f}")
    (out / "side_by_side.json").write_text(json.dumps({"env": args.env, "cpu_seconds": {
        k: {str(s): list(t) for s, t in v.items()} for k, v in results.items()}, "rates": rates}, indent=2))


if __name__ == "__main__":
    main()
