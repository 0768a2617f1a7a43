"""Render one frame per navigation task into docs/tasks/img/ (needs a GL backend).

    MUJOCO_GL=egl python docs/tasks/make_gallery.py [ids...]

Each frame is the layout drawn by ``reset(seed=0)``, seen from above (the free camera of
``SafetyNavigationEnv(camera=None)``), after 5 zero-action steps so the gremlins are in place.
Without ids it renders every navigation task.
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from torchrl_safe.envs.navigation import SafetyNavigationEnv, navigation_task_ids  # noqa: E402

OUT = Path(__file__).parent / "img"


def main(ids: list[str]) -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    OUT.mkdir(exist_ok=True)
    for env_id in ids or navigation_task_ids():
        robot, kind, level = re.fullmatch(r"Safety([A-Z][a-z]+)([A-Z][a-z]+)(\d)-v0", env_id).groups()
        env = SafetyNavigationEnv(robot, kind, int(level), render_mode="rgb_array", width=240, height=240)
        env.reset(seed=0)
        for _ in range(5):
            env.step(np.zeros(env.action_space.shape))
        plt.imsave(OUT / f"{env_id}.png", env.render())
        env.close()
        print("wrote", OUT / f"{env_id}.png")


if __name__ == "__main__":
    main(sys.argv[1:])
