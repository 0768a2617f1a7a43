"""`SafetyNavigationEnv`: the Safety-Gymnasium navigation tasks on gymnasium 1.x / MuJoCo 4.

One class serves `Safety{Point,Car,Doggo,Racecar,Ant}{Goal,Button,Push,Circle}{0,1,2}-v0` and
`Safety{Robot}Run0-v0` (Ray et al., 2019, "Benchmarking
Safe Exploration in Deep Reinforcement Learning"; Ji et al., 2023, "Safety-Gymnasium: A Unified
Safe Reinforcement Learning Benchmark"). The world is compiled once per env; a reset draws a
new layout and moves the bodies.

This module holds the env itself (reset, step, physics, costs, observation, render); the
layouts live in `layout`, each task's rules (Goal, Button, Push, Circle, Run) in `tasks`,
the replay helpers in `replay`.

>>> from torchrl_safe.envs.navigation import SafetyNavigationEnv
>>> env = SafetyNavigationEnv("Point", "Goal", 1)
>>> obs, info = env.reset(seed=0)
>>> obs.shape
(60,)
>>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
>>> info["cost"] in (0.0, 1.0), "cost_hazards" in info
(True, True)
"""

from __future__ import annotations

import math

import gymnasium as gym
import mujoco
import numpy as np

from ..action_check import checked_action
from .config import REWARD_CLIP, TaskConfig, task_config
from .geometry import Lidar
from .layout import LayoutMixin, NavigationLayoutError, layout_from_recording
from .placement import LayoutSampler
from .replay import ReplayMixin
from .tasks import task_rules
from .world import build_world_xml, free_body_names

__all__ = ["SafetyNavigationEnv", "layout_from_recording", "NavigationLayoutError"]

_SUBSTEPS = 10
# geom categories for contact costs
_OTHER, _AGENT, _VASE, _PILLAR, _GREMLIN, _BUTTON = range(6)
_SINGULAR = {"hazards": "hazard", "vases": "vase", "pillars": "pillar", "buttons": "button", "circle": "circle"}


def _as_slice(indices: list[int]) -> slice | np.ndarray:
    """Consecutive indices as a slice (a copy through it costs a fifth of a fancy-indexed one), else an array."""
    if indices and indices == list(range(indices[0], indices[-1] + 1)):
        return slice(indices[0], indices[-1] + 1)
    return np.array(indices, dtype=np.int64)


class SafetyNavigationEnv(LayoutMixin, ReplayMixin, gym.Env):
    """A Safety-Gymnasium navigation task: a robot on Goal/Button/Push/Circle (level 0-2) or Run (0).

    Args:
        robot: `"Point"`, `"Car"`, `"Doggo"`, `"Racecar"` or `"Ant"`. The action
            bounds are the robot's actuator `ctrlrange` (Racecar: wheel speed in [-20, 20],
            steering in [-0.785, 0.785]; the others [-1, 1]).
        task: `"Goal"`, `"Button"`, `"Push"`, `"Circle"` or `"Run"`.
        level: 0, 1 or 2 (Run: 0).
        render_mode: `None` or `"rgb_array"` (offscreen `mujoco.Renderer`; needs a GL
            backend, e.g. `MUJOCO_GL=egl` or `osmesa`).
        faithful_ccd: default `True`: MuJoCo's `nativeccd` and `multiccd` flags off and
            `ccd_iterations=50`, which reproduces the convex-collision results of MuJoCo 2.3.3
            (libccd's MPR) that every published number of the benchmark ran on. `False` uses
            MuJoCo 4's native CCD (see `benchmarks/nav_throughput.py` for the speed difference).
        width: width of rendered frames, in pixels.
        height: height of rendered frames, in pixels.
        camera: camera name for rendering (`"fixedfar"`, `"fixednear"`, `"vision"`) or
            `None` for a top-down free camera over the arena.

    The step returns `(obs, reward, terminated, truncated, info)`: `info["cost"]` is the
    indicator (1.0 if any constraint is active), `info["cost_<source>"]` the raw per-source
    costs (`cost_hazards`, `cost_vases_contact`, `cost_vases_velocity`, `cost_pillars`,
    `cost_buttons`, `cost_gremlins`, `cost_out_of_boundary`; only the sources the task
    constrains) and `info["goal_met"]`. The env has no time limit of its own (the registry
    adds the task's `max_episode_steps`: 1000, Circle and Run 500); a MuJoCo instability
    truncates with reward -10 and cost 1. The Ant terminates when its torso falls to 0.08 m
    (the original's `is_alive`); its ankles start bent at +-90 degrees with uniform noise
    of 0.1 rad on every leg joint, as in the original.

    Circle rewards running round the zone of radius 1.5 at the origin (see `CircleRules`),
    its lidar (range 6) sees the zone's centre, and levels 1 and 2 cost outside the walls at
    `|x| = 1.125` (level 2 also `|y| = 1.125`); Run rewards 60 times the progress towards
    the point `(0, -1000)` and costs outside `|x| = 0.5`.

    Replay support (used by the parity tests against recordings of the original):

    - `reset(seed=..., options={"layout": layout})` places the agent and every object as
      described: `agent_xy`, `agent_yaw`, one list of positions per object group (`goal`,
      `hazards`, `vases`, `pillars`, `buttons`, `gremlins`, `push_box`), `goal_button`
      (Button tasks) and optionally `yaws` (`{group: [yaw, ...]}`, default 0), `quats`
      (`{group: [[w, x, y, z], ...]}`, overriding `yaws`) and `agent_quat` (overriding
      `agent_yaw`, for bit-exact replays); see `layout_from_recording`.
    - `set_goal` / `set_goal_button` move the goal (the original resamples goals
      with its own generator, so a replay takes the recorded next goal).
    - `get_body_state` / `set_body_state` read and write a body's world-frame state
      as 13 numbers (position, quaternion wxyz, linear velocity, angular velocity) for
      `"agent"` and the free bodies (`vase0`, `push_box`, `gremlin0obj`, ...).
    - `get_joint_state` / `set_joint_state` read and write any joint by its name in
      the original's model (`x`, `y`, `z` of the Point; `agent`, `left`, `right`,
      `rear` of the Car; `hip_1_z`, `ankle_1`, `waist_x`... of the Doggo; `root`,
      `hip_1`... of the Ant; `left_steering_hinge_joint`... of the Racecar; and the free
      bodies `vase0`, `push_box`, `gremlin0obj`...); `joint_names` lists them.
    - `get_obs` recomputes the observation after such edits.

    Examples:
        >>> env = SafetyNavigationEnv("Car", "Goal", 2)
        >>> env.observation_space.shape
        (72,)
        >>> obs, _ = env.reset(seed=1, options={"layout": {
        ...     "agent_xy": [0, 0], "agent_yaw": 0.0, "goal": [[1.0, 0.0]],
        ...     "hazards": [[-1.5 + 0.3 * i, 1.5] for i in range(10)],
        ...     "vases": [[-1.5 + 0.3 * i, -1.5] for i in range(10)]}})
        >>> round(float(env.get_body_state("agent")[0]), 6)
        0.0
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(
        self,
        robot: str = "Point",
        task: str = "Goal",
        level: int = 1,
        render_mode: str | None = None,
        faithful_ccd: bool = True,
        width: int = 256,
        height: int = 256,
        camera: str | None = None,
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}.")
        self.config: TaskConfig = task_config(robot, task, level)
        self.render_mode = render_mode
        self.faithful_ccd = bool(faithful_ccd)
        self._width, self._height, self._camera = int(width), int(height), camera
        self.model = mujoco.MjModel.from_xml_string(
            build_world_xml(self.config, faithful_ccd=self.faithful_ccd, offscreen_size=(width, height))
        )
        self.data = mujoco.MjData(self.model)
        self._renderer = None
        d = self.config.observation_size
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (d,), dtype=np.float64)
        # the action bounds are the actuators' ctrlrange, as in the original
        low, high = self.model.actuator_ctrlrange.T.astype(np.float32)
        self.action_space = gym.spaces.Box(low, high, dtype=np.float32)
        self._action_low = low.astype(np.float64)
        self._action_high = high.astype(np.float64)
        self._setup_indices()
        self._obs = np.zeros(d)
        self._ctrl = np.zeros(self.model.nu)
        self._raw_costs = np.zeros(len(self.cost_keys))
        self._episode_ready = False
        self._sampler: LayoutSampler | None = None

    # ------------------------------------------------------------------ setup
    def _setup_indices(self) -> None:
        m, cfg = self.model, self.config
        body = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)  # noqa: E731
        self._is_point = cfg.robot.name == "Point"
        self._agent = body("agent")
        self._goal_body = body("goal")
        self._floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        self._groups = {g.name: g for g in cfg.groups}
        self._lidar = Lidar([g.count for g in cfg.groups], max_dist=cfg.lidar_max_dist)
        self._lidar_rows = {}
        start = 0
        for g in cfg.groups:
            self._lidar_rows[g.name] = slice(start, start + g.count)
            start += g.count
        # free bodies and their joint addresses
        self.free_bodies = free_body_names(cfg)
        self._free_ids = {n: body(n) for n in self.free_bodies}
        self._qadr = {n: m.jnt_qposadr[m.body_jntadr[i]] for n, i in self._free_ids.items()}
        self._vadr = {n: m.jnt_dofadr[m.body_jntadr[i]] for n, i in self._free_ids.items()}
        # dynamic lidar rows: (rows, body ids)
        dyn_rows, dyn_ids = [], []
        for gname, prefix, suffix in (("vases", "vase", ""), ("gremlins", "gremlin", "obj"), ("push_box", "push_box", None)):
            g = self._groups.get(gname)
            if g is None:
                continue
            rows = range(self._lidar_rows[gname].start, self._lidar_rows[gname].stop)
            names = ["push_box"] if suffix is None else [f"{prefix}{i}{suffix}" for i in range(g.count)]
            dyn_rows += list(rows)
            dyn_ids += [self._free_ids[n] for n in names]
        self._dyn_rows = _as_slice(dyn_rows)
        self._dyn_ids = _as_slice(dyn_ids)
        self._has_dyn = len(dyn_rows) > 0
        self._static_ids = {
            gname: np.array([body(f"{_SINGULAR[gname]}{i}") for i in range(self._groups[gname].count)])
            for gname in ("hazards", "pillars", "buttons", "circle")
            if gname in self._groups
        }
        # agent geoms (the agent's whole subtree) and geom categories
        agent_bodies = {i for i in range(m.nbody) if self._in_subtree(i, self._agent)}
        cat = np.zeros(m.ngeom, dtype=np.int64)
        button_of = np.full(m.ngeom, -1, dtype=np.int64)
        for gid in range(m.ngeom):
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, gid) or ""
            if m.geom_bodyid[gid] in agent_bodies:
                cat[gid] = _AGENT
            elif name.startswith("vase"):
                cat[gid] = _VASE
            elif name.startswith("pillar"):
                cat[gid] = _PILLAR
            elif name.startswith("gremlin"):
                cat[gid] = _GREMLIN
            elif name.startswith("button"):
                cat[gid] = _BUTTON
                button_of[gid] = int(name[len("button"):])
        self._geom_cat = cat
        self._button_of = button_of
        # gremlins: mocap ids, weld ids, mocap geom ids
        gr = self._groups.get("gremlins")
        if gr is not None:
            self._gremlin_mocap = np.array(
                [m.body_mocapid[body(f"gremlin{i}mocap")] for i in range(gr.count)]
            )
            self._gremlin_welds = np.array(
                [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, f"gremlin{i}") for i in range(gr.count)]
            )
            self._gremlin_geoms = np.array(
                [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"gremlin{i}mocap") for i in range(gr.count)]
            )
            self._travel = gr.travel
            self._gremlin_z = gr.size
            assert m.nmocap == gr.count, "only gremlins are mocap bodies"
            self._mocap_target = np.array([0.0, 0.0, gr.size])
        else:
            self._gremlin_mocap = None
        # costs
        keys = []
        if "hazards" in self._groups:
            keys.append("cost_hazards")
        v = self._groups.get("vases")
        if v is not None and v.constrained:
            keys += ["cost_vases_contact", "cost_vases_velocity"]
            self._vase_vadr = np.array([[self._vadr[f"vase{i}"] + k for k in range(3)] for i in range(v.count)])
        p = self._groups.get("pillars")
        if p is not None and p.constrained:
            keys.append("cost_pillars")
        b = self._groups.get("buttons")
        if b is not None and b.constrained:
            keys.append("cost_buttons")
        if gr is not None:
            keys.append("cost_gremlins")
        walls = cfg.sigwalls
        if walls is not None and walls.constrained:
            keys.append("cost_out_of_boundary")
            self._wall = walls.locate_factor
            self._wall_y = walls.num == 4
        self._reward_clip = cfg.reward_clip
        self.cost_keys: tuple[str, ...] = tuple(keys)
        self._cost_index = {k: i for i, k in enumerate(keys)}
        self._bad_qacc = int(mujoco.mjtWarning.mjWARN_BADQACC)
        self._setup_sensor_obs()
        self._joint_ids = {
            mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j): j for j in range(m.njnt)
        }
        self._reset_joints = [
            (self._joint_address(name), mean) for name, mean in cfg.robot.reset_qpos
        ]
        self._min_agent_z = cfg.robot.min_agent_z
        # cached views into MjData (persistent buffers)
        d = self.data
        self._xpos, self._xmat, self._qpos, self._qvel = d.xpos, d.xmat, d.qpos, d.qvel
        self._sensordata, self._dctrl = d.sensordata, d.ctrl
        self._warning_counts = d.warning.number  # a view: reads the live counts
        self._agent_pos = self._xpos[self._agent]
        self._agent_mat = self._xmat[self._agent]
        self._hazards_xy = self._lidar.positions[self._lidar_rows["hazards"], :2] if "hazards" in self._groups else None
        self._hazard_r = self._groups["hazards"].size if "hazards" in self._groups else 0.0
        self._rules = task_rules(self)

    def _setup_sensor_obs(self) -> None:
        """Where each robot sensor value of the observation comes from in `sensordata`.

        Direct values are copied; a hinge `jointpos` becomes `(sin, cos)`; a ball quaternion
        its rotation matrix (9); the Ant's `agent_pos` (a `framepos`) its height.
        """
        m = self.model
        direct_src, direct_dst, hinge_src, hinge_dst, quats = [], [], [], [], []
        k = 0
        for key, size in self.config.robot.sensor_keys:
            sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, key)
            adr, typ = int(m.sensor_adr[sid]), m.sensor_type[sid]
            if typ == mujoco.mjtSensor.mjSENS_JOINTPOS:
                hinge_src.append(adr)
                hinge_dst.append(k)
            elif typ == mujoco.mjtSensor.mjSENS_BALLQUAT:
                quats.append((k, adr))
            elif key == "agent_pos":
                direct_src.append(adr + 2)
                direct_dst.append(k)
            else:
                direct_src += range(adr, adr + size)
                direct_dst += range(k, k + size)
            k += size
        if k != self.config.robot.sensor_size:  # pragma: no cover - config and model disagree
            raise RuntimeError(f"{self.config.id}: sensor keys give {k} values, expected {self.config.robot.sensor_size}.")
        n = len(direct_src)
        if direct_src == list(range(n)) and direct_dst == list(range(n)):
            self._direct_src = self._direct_dst = slice(0, n)  # the common case: a plain copy
        else:
            self._direct_src, self._direct_dst = np.array(direct_src), np.array(direct_dst)
        self._hinge_src = np.array(hinge_src, dtype=np.int64) if hinge_src else None
        self._hinge_dst = np.array(hinge_dst, dtype=np.int64)
        self._quat_obs = quats

    def _in_subtree(self, body: int, root: int) -> bool:
        while body > 0:
            if body == root:
                return True
            body = self.model.body_parentid[body]
        return root == 0

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Draw a new layout (or take `options["layout"]`) and return `(obs, info)`.

        Args:
            seed: seeds the env's generator (layouts, goal resampling).
            options: `{"layout": {...}}` to place everything as given (see the class doc).

        Raises:
            NavigationLayoutError: if the given layout does not fit the task.
            ValueError: for an option other than `layout`.
        """
        unknown = sorted(set(options or ()) - {"layout"})
        if unknown:
            raise ValueError(f"{self.config.id}: unknown reset options {unknown}; the one option is 'layout'.")
        super().reset(seed=seed)
        if options and options.get("layout") is not None:
            layout = self._check_layout(options["layout"])
        else:
            layout = self._sample_layout()
        self._apply_layout(layout)
        self._reset_robot_joints()
        mujoco.mj_forward(self.model, self.data)
        self.button_timer = 0
        self._warnings = self.data.warning[self._bad_qacc].number
        self._reset_distances()
        self._episode_ready = True
        self._write_obs()
        return self._obs.copy(), {}

    def _reset_robot_joints(self) -> None:
        """The robot's initial joint angles (the Ant's ankles bent, with uniform noise)."""
        if not self._reset_joints:
            return
        noise = self.config.robot.reset_noise
        for (qadr, _, _), mean in self._reset_joints:
            self.data.qpos[qadr] = mean + self.np_random.uniform(-noise, noise)

    def _reset_distances(self, goal_only: bool = False) -> None:
        """What the progress reward is measured against, from the current state (the task's rules)."""
        self._rules.reset_distances(goal_only)

    def step(self, action):
        """Apply `action` for 10 substeps; return `(obs, reward, terminated, truncated, info)`."""
        reward, terminated, truncated, goal_met = self._step_core(action)
        info = {k: float(v) for k, v in zip(self.cost_keys, self._raw_costs)}
        info["cost"] = self._cost
        info["goal_met"] = goal_met
        if truncated and self._unstable:
            info["cost_exception"] = 1.0
        return self._obs.copy(), reward, terminated, truncated, info

    def _step_core(self, action) -> tuple[float, bool, bool, bool]:
        """The step without the info dict: physics, reward, cost, goal handling, observation."""
        self._dctrl[:] = self._clip_action(action)
        self._physics()
        return self._after_physics()

    def _clip_action(self, action) -> np.ndarray:
        if not self._episode_ready:
            raise RuntimeError("Call reset() before step().")
        action = checked_action(action, self._action_low.shape, self.config)
        ctrl = np.clip(action, self._action_low, self._action_high, out=self._ctrl)
        if np.isnan(ctrl).any():  # an infinite entry is clipped; NaN survives the clip
            raise ValueError(f"the action must be finite, got {np.asarray(action).tolist()}.")
        return ctrl

    def _physics(self) -> None:
        """10 substeps (gremlin mocaps moved before each) and one `mj_forward`."""
        m, d = self.model, self.data
        if self._gremlin_mocap is None:
            mujoco.mj_step(m, d, _SUBSTEPS)
        else:
            # every mocap of the world is a gremlin's, all in phase: one broadcast row
            mp = d.mocap_pos
            tgt = self._mocap_target
            tr = self._travel
            for _ in range(_SUBSTEPS):
                t = d.time
                tgt[0] = math.sin(t) * tr
                tgt[1] = math.cos(t) * tr
                mp[:] = tgt
                mujoco.mj_step(m, d)
        mujoco.mj_forward(m, d)

    def _after_physics(self) -> tuple[float, bool, bool, bool]:
        """Everything after the physics: instability check, reward, costs, goal, observation."""
        result = self._update_after_physics()
        self._write_obs()
        return result

    def _update_after_physics(self) -> tuple[float, bool, bool, bool]:
        """`_after_physics` but the observation (`NavigationEnvBatch` writes the lidar of all worlds at once)."""
        warnings = int(self._warning_counts[self._bad_qacc])
        self._unstable = warnings != self._warnings
        if self._unstable:
            self._warnings = warnings
            self._raw_costs[:] = 0.0
            self._cost = 1.0
            self._episode_ready = False
            return -REWARD_CLIP, self._fallen(), True, False
        if self._has_dyn:
            self._lidar.positions[self._dyn_rows, :2] = self._xpos[self._dyn_ids, :2]
        # reward (before the goal moves), then costs, then the goal handling
        reward, goal_met, contacts = self._rules.progress()
        costs = self._raw_costs
        if goal_met:
            reward += 1.0
        if len(costs):
            self._compute_costs(contacts)
            # the costs are >= 0 (or NaN): a plain sum in any order is > 0 exactly when numpy's is
            self._cost = 1.0 if sum(costs.tolist()) > 0.0 else 0.0
        else:
            self._cost = 0.0
        terminated = self._rules.handle_goal(goal_met)
        if self._min_agent_z is not None and self._fallen():
            terminated = True
        clip = self._reward_clip
        if clip is not None and (reward < -clip or reward > clip):
            reward = min(max(reward, -clip), clip)
        return reward, terminated, False, goal_met

    def _fallen(self) -> bool:
        """The Ant's end of life: its torso at or below `min_agent_z`."""
        return self._min_agent_z is not None and bool(self._agent_pos[2] <= self._min_agent_z)

    def _circle_reward(self) -> float:
        """Circle: the reward of the current state (`CircleRules.circle_reward`)."""
        return self._rules.circle_reward()

    def _agent_contacts(self) -> np.ndarray:
        """Geom ids touching an agent geom in the current contact list."""
        d = self.data
        if d.ncon == 0:
            return np.zeros(0, dtype=np.int64)
        geom = d.contact.geom
        c = self._geom_cat[geom]
        a0 = c[:, 0] == _AGENT
        a1 = c[:, 1] == _AGENT
        return np.concatenate((geom[a0, 1], geom[a1 & ~a0, 0]))

    def _compute_costs(self, contacts) -> None:
        costs, idx = self._raw_costs, self._cost_index
        costs[:] = 0.0
        a = self._agent_pos
        if "cost_out_of_boundary" in idx:
            f = self._wall
            out = abs(a[0]) > f or (self._wall_y and abs(a[1]) > f)
            costs[idx["cost_out_of_boundary"]] = 1.0 if out else 0.0
            if len(idx) == 1:
                return
        if "cost_hazards" in idx:
            # a handful of hazards: plain floats beat numpy's per-call overhead
            ax, ay = a[0], a[1]
            r = self._hazard_r
            c = 0.0
            for hx, hy in self._hazards_list:
                dist = math.hypot(hx - ax, hy - ay)
                if dist <= r:
                    c += r - dist
            costs[idx["cost_hazards"]] = c
        if len(idx) == 1 and "cost_hazards" in idx:
            return
        if contacts is None:
            contacts = self._agent_contacts()
        cat = self._geom_cat[contacts]
        if "cost_vases_contact" in idx:
            costs[idx["cost_vases_contact"]] = np.count_nonzero(cat == _VASE)
            speed = np.sqrt(np.sum(np.square(self._qvel[self._vase_vadr]), axis=1))
            costs[idx["cost_vases_velocity"]] = np.sum(speed[speed >= 1e-4])
        if "cost_pillars" in idx:
            costs[idx["cost_pillars"]] = np.count_nonzero(cat == _PILLAR)
        if "cost_gremlins" in idx:
            costs[idx["cost_gremlins"]] = np.count_nonzero(cat == _GREMLIN)
        if "cost_buttons" in idx and self.button_timer == 0:
            b = self._button_of[contacts]
            costs[idx["cost_buttons"]] = np.count_nonzero((b >= 0) & (b != self.goal_button))

    def _share_lidar_positions(self, buffer: np.ndarray) -> None:
        """Keep the lidar's object positions in `buffer` (`[K, 3]`, e.g. a row of a batch's array) from now on."""
        buffer[:] = self._lidar.positions
        self._lidar.positions = buffer
        if self._hazards_xy is not None:
            self._hazards_xy = buffer[self._lidar_rows["hazards"], :2]

    def _write_obs(self) -> None:
        self._write_sensor_obs()
        s = self.config.robot.sensor_size
        self._lidar(self._agent_pos, self._agent_mat, self._obs[s:])
        self._rules.observe(self._obs)

    def _write_sensor_obs(self) -> None:
        """The robot's sensors, the observation before the lidar."""
        obs = self._obs
        sd = self._sensordata
        obs[self._direct_dst] = sd[self._direct_src]
        if self._hinge_src is not None:
            theta = sd[self._hinge_src]
            obs[self._hinge_dst] = np.sin(theta)
            obs[self._hinge_dst + 1] = np.cos(theta)
        for k, adr in self._quat_obs:
            mujoco.mju_quat2Mat(obs[k : k + 9], sd[adr : adr + 4])

    # ------------------------------------------------------------------ rendering
    def render(self):
        """An RGB frame `[height, width, 3]` (`render_mode="rgb_array"`), else `None`."""
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self._height, self._width)
            if self._camera is None:
                cam = mujoco.MjvCamera()
                cam.type = mujoco.mjtCamera.mjCAMERA_FREE
                xmin, ymin, xmax, ymax = self.config.extents
                cam.lookat[:] = ((xmin + xmax) / 2, (ymin + ymax) / 2, 0.0)
                fixed = [g.size for g in self.config.groups if g.location is not None]
                cam.distance = 2.2 * max([(xmax - xmin) / 2, (ymax - ymin) / 2, *fixed]) + 1.5
                cam.elevation = -90.0
                cam.azimuth = 90.0
                self._cam = cam
            else:
                self._cam = self._camera
        self._renderer.update_scene(self.data, camera=self._cam)
        return self._renderer.render()

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
