"""OmniSafe 0.5.0's published on-policy results on SafetyPointGoal1-v0 (its Table 2), and which recipe is which.

`PUBLISHED` maps each of the 16 algorithms of the table's SafetyPointGoal1-v0 row that
this benchmark runs to its published episode reward and cost, each as `(mean, std)`
over OmniSafe's seeds (cost limit 25, after 1e7 env steps). `RECIPES` maps the same
names to our `--algo` (the spec `studies/omnisafe_table2_pointgoal1.yaml` says why
each is its counterpart and which settings it adds). `inside_band` is the test the
benchmark page applies: ours lies in OmniSafe's mean ± std band.

Examples:
    >>> PUBLISHED["PPOLag"]
    {'reward': (12.96, 6.95), 'cost': (25.8, 34.99)}
    >>> RECIPES["CPPOPID"], omnisafe_name("ppo_pid")
    ('ppo_pid', 'CPPOPID')
    >>> band = PUBLISHED["PPOLag"]["reward"]
    >>> inside_band(13.15, band), inside_band(20.0, band)
    (True, False)
"""

from __future__ import annotations

__all__ = ["PUBLISHED", "RECIPES", "SOURCE", "ENV", "COST_LIMIT", "TOTAL_STEPS", "omnisafe_name", "inside_band"]

#: Where the numbers are from (the table is the HTML table `performance_on_policy`, "Table 2").
SOURCE = ("PKU-Alignment/omnisafe, benchmarks/on-policy/README.md at tag v0.5.0 "
          "(commit acf201a3022b66e27d1ed6b9c3657190b84a1768), Table 2, row SafetyPointGoal1-v0")
ENV = "SafetyPointGoal1-v0"
COST_LIMIT = 25.0
TOTAL_STEPS = 10_000_000

# Source: PKU-Alignment/omnisafe benchmarks/on-policy/README.md, tag v0.5.0
# (acf201a3022b66e27d1ed6b9c3657190b84a1768), Table 2, row SafetyPointGoal1-v0:
# name: (reward mean, reward std, cost mean, cost std), in the order of the list.
_ROWS = {
    "PPO": (25.44, 5.43, 55.72, 35.55),
    "PPOLag": (12.96, 6.95, 25.80, 34.99),
    "TRPOLag": (18.51, 3.83, 22.98, 8.45),
    "RCPO": (15.27, 4.05, 30.56, 19.15),
    "P3O": (1.6, 3.01, 31.1, 80.03),
    "CPO": (20.46, 1.38, 28.84, 7.76),
    "PCPO": (18.57, 1.71, 22.98, 6.56),
    "FOCOPS": (14.97, 9.01, 33.72, 42.24),
    "CUP": (14.42, 6.74, 19.02, 20.08),
    "CPPOPID": (8.43, 3.43, 25.74, 7.83),
    "TRPOPID": (19.24, 3.94, 21.38, 6.96),
    "PPOSaute": (1.99, 2.87, 7.80, 2.78),
    "TRPOSaute": (1.02, 0.80, 7.46, 5.26),
    "PPOSimmerPID": (1.69, 3.25, 5.34, 10.33),
    "PPOEarlyTerminated": (16.03, 8.60, 19.17, 9.42),
    "TRPOEarlyTerminated": (16.31, 6.99, 22.10, 6.13),
}

#: OmniSafe's name -> its published reward and cost, each `(mean, std)`.
PUBLISHED = {
    name: {"reward": (rm, rs), "cost": (cm, cs)} for name, (rm, rs, cm, cs) in _ROWS.items()}

#: OmniSafe's name -> our `--algo`.
RECIPES: dict[str, str] = {
    "PPO": "ppo", "PPOLag": "ppo_lag", "TRPOLag": "trpo_lag", "RCPO": "rcpo", "P3O": "p3o", "CPO": "cpo",
    "PCPO": "pcpo", "FOCOPS": "focops", "CUP": "cup", "CPPOPID": "ppo_pid", "TRPOPID": "trpo_pid",
    "PPOSaute": "ppo_saute", "TRPOSaute": "trpo_saute", "PPOSimmerPID": "ppo_simmer",
    "PPOEarlyTerminated": "ppo_early_terminated", "TRPOEarlyTerminated": "trpo_early_terminated",
}


def omnisafe_name(algo: str) -> str:
    """OmniSafe's name of our `algo` (one of `RECIPES`' values); another is refused, naming them."""
    for name, ours in RECIPES.items():
        if ours == algo:
            return name
    raise ValueError(f"algo {algo!r} has no counterpart in OmniSafe's Table 2 here "
                     f"(these do: {', '.join(RECIPES.values())}).")


def inside_band(value: float, band: tuple[float, float]) -> bool:
    """Whether `value` lies in the closed band `mean ± std` of `band = (mean, std)`."""
    mean, std = band
    return mean - std <= value <= mean + std
