# exo-gym sweep: population-based training of episodic PPO on the paper's problem (nominal scenario).
# Four trials train at once; every 8192 steps PBT replaces the worst quarter by copies of the best
# (their checkpoint, learning rate and clip range perturbed).  A few minutes on two cores:
#   exo-gym sweep --config agents/configs/sweep_episodic_nominal.yaml
name: episodic-nominal
train:
  mode: episodic
  controller: smc_irc
  scenario: nominal
  timesteps: 49152           # per trial
  n_envs: 16
  set:
    eval_freq: 8192
    eval_episodes: 4           # nominal: every seed is the same episode
    checkpoint_freq: 8192
search:
  learning_rate: {loguniform: [3.0e-4, 3.0e-3]}      # PBT mutates these two ...
  clip_range: {uniform: [0.1, 0.3]}
  env_kwargs.params: {choice: ["wn,zeta", "lam,K,wn,zeta"]}   # ... and keeps the gain set of a lineage
  seed: {grid: [0, 1]}
scheduler:
  type: pbt
  perturbation_interval: 8192
  quantile_fraction: 0.25
  resample_probability: 0.25
num_samples: 2                 # x 2 seeds = 4 trials
resources: {cpu: 1}
evaluation:
  top_k: 2
  episodes: 10
  seed: 0
