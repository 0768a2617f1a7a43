site_name: torchrl_safe
site_description: Safe reinforcement learning for TorchRL
theme:
  name: readthedocs
nav:
  - Home: index.md
  - The cost convention: costs.md
  - "OmniSafe's settings, field by field": omnisafe-settings.md
  - Training speed: performance.md
  - Reproducing Safety First: reproducing-safety-first.md
  - Benchmarks: benchmarks.md
  - Tutorials:
      - Add a cost to any TorchRL env: tutorials/add-a-cost.md
      - PPO-Lagrangian in your own TorchRL loop: tutorials/ppo-lagrangian.md
      - PID Lagrangian vs gradient Lagrangian: tutorials/pid-lagrangian.md
      - The multiplier in TorchRL's Trainer: tutorials/trainer-hook.md
      - Training on SafetyPointGoal1 with TorchRL: tutorials/navigation.md
      - PPO-Lagrangian on a Circle task: tutorials/circle.md
      - "Almost surely safe: Sauté and Simmer": tutorials/saute-simmer.md
      - "IP3O: incentivising safer actions": tutorials/ip3o.md
      - Trust regions and CPO in TorchRL: tutorials/trust-regions.md
      - Off-policy safe RL in TorchRL: tutorials/off-policy.md
      - Hyperparameter studies on Ray Tune: tutorials/studies.md
  - Tasks:
      - Velocity tasks: tasks/velocity.md
      - Navigation tasks: tasks/navigation.md
  - API reference:
      - torchrl_safe.envs: api/envs.md
      - torchrl_safe.objectives: api/objectives.md
      - torchrl_safe.optim: api/optim.md
      - torchrl_safe.lagrange: api/lagrange.md
      - Recipes: api/recipes.md
      - Studies: api/studies.md
      - Command line: api/cli.md
      - Sauté and Simmer: api/saute.md
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: google
            docstring_options:
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            heading_level: 2
            members_order: source
            merge_init_into_class: true
