# PPO hyperparameters for ExoLeg-v0, mode="schedule" (the action sets the gains for the next
# decision interval of 20 ms; 500 decisions per 10 s episode).
#
# The ExoLeg-v0 section is in rl-zoo3's format, so this file also works as
#   python -m rl_zoo3.train --algo ppo --env ExoLeg-v0 --gym-packages exo_gym \
#       --conf-file agents/configs/schedule.yaml --env-kwargs mode:"'schedule'" \
#       scenario:"'realistic'" params:"'lam,K,phi,wn,zeta'" w_ci:0.02
# Every value can be overridden from the command line: exo-gym train --set n_epochs=5
ExoLeg-v0:
  n_envs: 16
  n_timesteps: 2000000
  policy: MlpPolicy
  # errors, sliding variable and gains are each scaled to order one by the env; the running
  # normalisation fixes what the fixed scales miss, and the reward scale changes with the scenario
  normalize: "dict(norm_obs=True, norm_reward=True)"
  n_steps: 256
  batch_size: 1024
  n_epochs: 5
  learning_rate: 0.0003
  gamma: 0.98
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs:
    net_arch: [64, 64]
    # exploration noise on the gains is itself chattering (every gain change moves tau): keep it small
    log_std_init: -2.0

# Options of `exo-gym train` that are not PPO hyperparameters (rl-zoo3 ignores this section).
exo_gym:
  env_kwargs:
    mode: schedule
    controller: smc_irc
    scenario: realistic
    # the five gains of SMC + IRC, each shared by the three joints (ratios of Table 3 kept)
    params: lam,K,phi,wn,zeta
    # J's scales come from the nominal scenario; on `realistic` the encoder noise makes every
    # gain set's CI about 90x the nominal one, so with w_ci = 1 the CI term is ~97 % of J and
    # tuning J is tuning CI alone.  w_ci = 0.02 makes Table 3's RMSE and CI terms of J of the
    # same size there, as they are (3 and 3) on the nominal scenario.
    w_ci: 0.02
  eval_freq: 100000
  eval_episodes: 8
  checkpoint_freq: 100000
  torch_threads: 1
  numba_threads: 1         # threads of the batch kernel (native vec env)
  vec_env: auto
  time_limit_min: 0
