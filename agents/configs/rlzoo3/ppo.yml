# rl-zoo3's hyperparameters for PPO on ExoLeg-v0, schedule mode, realistic scenario: the ExoLeg-v0
# section of agents/configs/schedule.yaml (the config `exo-gym train` reads) with its env arguments
# under rl-zoo3's own key env_kwargs (tests/examples/test_rl_libraries.py checks that the two agree).
#
#   python -m rl_zoo3.train --algo ppo --env ExoLeg-v0 --gym-packages exo_gym \
#       --conf-file agents/configs/rlzoo3/ppo.yml
#   python -m rl_zoo3.enjoy --algo ppo --env ExoLeg-v0 --gym-packages exo_gym --folder logs \
#       --no-render -n 500
ExoLeg-v0:
  env_kwargs:
    mode: schedule
    controller: smc_irc
    scenario: realistic
    params: lam,K,phi,wn,zeta
    w_ci: 0.02
  n_envs: 16
  n_timesteps: 2000000
  policy: MlpPolicy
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
    log_std_init: -2.0
