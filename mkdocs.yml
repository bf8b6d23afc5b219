site_name: exo-gym
site_description: >-
  A 3-DOF lower-limb exoskeleton under sliding-mode control: a fast simulator, the Gymnasium
  environment ExoLeg-v0 and gain tuners (scipy, PPO)
docs_dir: docs
site_dir: site
strict: true
# the tables benchmarks/results.py writes are included into results.md (--8<--), not pages of their own
exclude_docs: |
  results/*/*.md
  !results/agents/*.md

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  font: false              # system fonts: the site needs nothing from the network

nav:
  - Home: index.md
  - The model and its derivation: model.md
  - Controllers: controllers.md
  - Write your own controller: custom-controller.md
  - Measured gait: reference-gait.md
  - Scenarios: scenarios.md
  - Adding a disturbance channel: adding-a-channel.md
  - The Gymnasium environment: env.md
  - Tuning the gains: tuning.md
  - Which chattering reduction?: benchmark.md
  - PPO agents: agents.md
  - PPO sweeps: sweep.md
  - Using ExoLeg-v0 in your RL library: rl-libraries.md
  - Running on a cluster: cluster.md
  - Deploying to a device: deploying.md
  - Results:
      - Results: results.md
      - "Evaluation report: episodic PPO, nominal": results/agents/ppo_episodic_nominal_evaluation.md
      - "Evaluation report: schedule PPO, realistic": results/agents/ppo_schedule_realistic_evaluation.md
      - "Evaluation report: schedule PPO, realistic, warm start": results/agents/ppo_schedule_realistic_warmstart_evaluation.md
  - Performance: performance.md
  - Safety and limits: safety.md
  - Reproducibility and tests: reproducibility.md

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
