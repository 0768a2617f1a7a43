"""The algorithms of the on-policy loop, one module per family: `ppo`, `penalty`, `trust_region`, `saute`.

The table of all of them is `torchrl_safe.recipes.registry.ALGORITHMS`.
"""
