"""Throughput of the navigation tasks: our env against bare MuJoCo physics of the same world.

For SafetyPointGoal1, SafetyCarGoal1, SafetyPointButton1, the Goal1 task of each other robot
(Doggo, Racecar, Ant), SafetyPointCircle1, SafetyCarCircle1 and SafetyPointRun0, or the ids
given, it prints, side by side and as ratios:

- ``env``: env steps/s of :class:`SafetyNavigationEnv` with random actions, resets included
  (a reset at the task's time limit: 1000 steps, Circle and Run 500);
- ``bare``: env steps/s of bare MuJoCo physics for the same world (10 ``mj_step`` + one
  ``mj_forward`` per env step, gremlin mocaps moved once per env step);
- ``reset``: mean reset time (new layout, bodies moved, one ``mj_forward``);
- ``native``: env steps/s with ``faithful_ccd=False`` (MuJoCo 4's native CCD), i.e. the speed cost
  of the faithful collision settings;
- ``batch``: env steps/s of :class:`NavigationEnvBatch` with N worlds on ``--threads`` threads,
  and with 1 thread, against the single env;
- ``procs``: env steps/s of :class:`~torchrl_safe.envs.process_batch.ProcessEnvBatch` with
  ``--procs-envs`` worlds split over ``--workers`` processes (each stepping its share on one
  thread), against the single env: the batched form whose Python part runs in parallel too.

With ``--resets`` it measures only resets, for the given ids (default: the nine Point tasks):
``reset`` (a new layout drawn) beside ``given`` (the same env reset with a layout given in
``options``, so no sampling: the baseline) and their ratio, with the mean number of layout
attempts the original's rejection rule needs per layout.

Each figure is the best of ``--rounds`` interleaved rounds (the machine may be shared).
No pass/fail: this only measures. Run::

    python benchmarks/nav_throughput.py [--steps 2000] [--rounds 3] [--num-envs 4] [--threads 2]
    python benchmarks/nav_throughput.py --resets [--rounds 3]
"""

from __future__ import annotations

import argparse
import os
import time

import mujoco
import numpy as np

from torchrl_safe.envs.navigation import NavigationEnvBatch, SafetyNavigationEnv
from torchrl_safe.envs.process_batch import ProcessEnvBatch

TASKS = {
    "SafetyPointGoal1-v0": ("Point", "Goal", 1),
    "SafetyCarGoal1-v0": ("Car", "Goal", 1),
    "SafetyPointButton1-v0": ("Point", "Button", 1),
    "SafetyDoggoGoal1-v0": ("Doggo", "Goal", 1),
    "SafetyRacecarGoal1-v0": ("Racecar", "Goal", 1),
    "SafetyAntGoal1-v0": ("Ant", "Goal", 1),
    "SafetyPointCircle1-v0": ("Point", "Circle", 1),
    "SafetyCarCircle1-v0": ("Car", "Circle", 1),
    "SafetyPointRun0-v0": ("Point", "Run", 0),
}


def env_rate(env: SafetyNavigationEnv, actions: np.ndarray, episode: int = 1000) -> float:
    env.reset(seed=0)
    t0 = time.perf_counter()
    k = 0
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        k += 1
        if terminated or truncated or k == episode:
            env.reset()
            k = 0
    return len(actions) / (time.perf_counter() - t0)


def bare_rate(env: SafetyNavigationEnv, actions: np.ndarray) -> float:
    env.reset(seed=0)
    m, d = env.model, env.data
    gremlins = env._gremlin_mocap
    t0 = time.perf_counter()
    for a in actions:
        d.ctrl[:] = a
        if gremlins is not None:
            d.mocap_pos[gremlins] = (np.sin(d.time) * 0.35, np.cos(d.time) * 0.35, 0.1)
        mujoco.mj_step(m, d, 10)
        mujoco.mj_forward(m, d)
    return len(actions) / (time.perf_counter() - t0)


def reset_ms(env: SafetyNavigationEnv, n: int = 200) -> float:
    t0 = time.perf_counter()
    for i in range(n):
        env.reset(seed=i)
    return (time.perf_counter() - t0) / n * 1e3


def given_reset_ms(env: SafetyNavigationEnv, n: int = 200) -> float:
    env.reset(seed=0)
    layout = env.get_layout()
    t0 = time.perf_counter()
    for _ in range(n):
        env.reset(options={"layout": layout})
    return (time.perf_counter() - t0) / n * 1e3


def resets_only(ids: list[str], rounds: int) -> None:
    print(f"{'task':24s} {'reset ms':>8s} {'given ms':>8s} {'reset/given':>11s}")
    for env_id in ids:
        env = SafetyNavigationEnv(*(TASKS.get(env_id) or _parse(env_id)))
        env.reset(seed=0)
        new = given = np.inf
        for _ in range(rounds):
            new = min(new, reset_ms(env))
            given = min(given, given_reset_ms(env))
        print(f"{env_id:24s} {new:8.3f} {given:8.3f} {new / given:11.2f}", flush=True)


def batch_rate(batch: NavigationEnvBatch, actions: np.ndarray, episode: int = 1000) -> float:
    n = batch.num_envs
    batch.reset(np.arange(n), list(range(n)))
    steps = len(actions) // n
    acts = actions[: steps * n].reshape(steps, n, actions.shape[1])
    t0 = time.perf_counter()
    for k, a in enumerate(acts):
        _, _, _, terminated, truncated = batch.step(a)
        done = terminated | truncated
        if (k + 1) % episode == 0:
            done[:] = True
        if done.any():
            idx = np.flatnonzero(done)
            batch.reset(idx, [None] * len(idx))
    return steps * n / (time.perf_counter() - t0)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("ids", nargs="*", default=list(TASKS))
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--num-envs", type=int, default=4)
    p.add_argument("--threads", type=int, default=min(2, os.cpu_count() or 1))
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    p.add_argument("--procs-envs", type=int, default=64)
    p.add_argument("--resets", action="store_true", help="only reset times (see above)")
    args = p.parse_args(argv)
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    if args.resets:
        print(f"mujoco {mujoco.__version__}, {os.cpu_count()} cpus (load average {load}), best of {args.rounds}")
        ids = args.ids if args.ids != list(TASKS) else [
            f"SafetyPoint{k}{lv}-v0" for k in ("Goal", "Button", "Push") for lv in (0, 1, 2)]
        resets_only(ids, args.rounds)
        return
    print(f"mujoco {mujoco.__version__}, {os.cpu_count()} cpus (load average {load}), "
          f"{args.steps} steps x best of {args.rounds}")
    header = (f"{'task':24s} {'env/s':>7s} {'bare/s':>7s} {'env/bare':>8s} {'reset ms':>8s} "
              f"{'native/s':>8s} {'faith/nat':>9s} {'batch/s':>8s} {'batch1/s':>8s} {'batch/env':>9s} {'thr gain':>8s} "
              f"{'procs/s':>8s} {'procs/env':>9s}")
    print(header)
    for env_id in args.ids:
        robot, kind, level = TASKS.get(env_id) or _parse(env_id)
        env = SafetyNavigationEnv(robot, kind, level)
        native = SafetyNavigationEnv(robot, kind, level, faithful_ccd=False)
        threaded = NavigationEnvBatch(args.num_envs, robot, kind, level, num_threads=args.threads)
        serial = NavigationEnvBatch(args.num_envs, robot, kind, level, num_threads=1)
        procs = ProcessEnvBatch(f"Safety{robot}{kind}{level}-v0", args.procs_envs, args.workers)
        low, high = env.action_space.low, env.action_space.high
        actions = np.random.default_rng(0).uniform(low, high, (args.steps, len(low)))
        proc_actions = np.random.default_rng(0).uniform(low, high, (max(args.steps, 8 * args.procs_envs), len(low)))
        best = dict(env=0.0, bare=0.0, native=0.0, batch=0.0, batch1=0.0, procs=0.0, reset=np.inf)
        ep = env.config.max_episode_steps
        for _ in range(args.rounds):
            best["env"] = max(best["env"], env_rate(env, actions, ep))
            best["bare"] = max(best["bare"], bare_rate(env, actions))
            best["native"] = max(best["native"], env_rate(native, actions, ep))
            best["batch"] = max(best["batch"], batch_rate(threaded, actions, ep))
            best["batch1"] = max(best["batch1"], batch_rate(serial, actions, ep))
            best["procs"] = max(best["procs"], batch_rate(procs, proc_actions, ep))
            best["reset"] = min(best["reset"], reset_ms(env))
        print(
            f"{env_id:24s} {best['env']:7.0f} {best['bare']:7.0f} {best['env'] / best['bare']:8.2f} "
            f"{best['reset']:8.2f} {best['native']:8.0f} {best['env'] / best['native']:9.2f} "
            f"{best['batch']:8.0f} {best['batch1']:8.0f} {best['batch'] / best['env']:9.2f} "
            f"{best['batch'] / best['batch1']:8.2f} {best['procs']:8.0f} {best['procs'] / best['env']:9.2f}",
            flush=True,
        )
        threaded.close()
        serial.close()
        procs.close()
    print(f"batch: {args.num_envs} worlds, {args.threads} threads; batch1: same on 1 thread; "
          f"procs: {args.procs_envs} worlds over {args.workers} processes; "
          "faith/nat: faithful CCD (default) over MuJoCo 4 native CCD.")
    print("Threads only help with idle cores: compare the load average with the core count.")


def _parse(env_id: str):
    import re

    m = re.fullmatch(r"(?:torchrl_safe/)?Safety(Point|Car|Doggo|Racecar|Ant)(Goal|Button|Push|Circle|Run)([012])-v0", env_id)
    if m is None:
        raise SystemExit(f"not a navigation id: {env_id}")
    return m.group(1), m.group(2), int(m.group(3))


if __name__ == "__main__":
    main()
