# PPO hyperparameters for ExoLeg-v0, mode="episodic" (one step = one whole episode: a bandit over
# the gains, with the scenario's drawn parameters as context).
#
# The ExoLeg-v0 section is in rl-zoo3's format, so this file also works as
#   python -m rl_zoo3.train --algo ppo --env ExoLeg-v0 --gym-packages exo_gym \
#       --conf-file agents/configs/episodic.yaml --env-kwargs mode:"'episodic'" scenario:"'nominal'"
# Every value can be overridden from the command line: exo-gym train --set learning_rate=1e-3
# (dotted keys reach nested values: --set env_kwargs.duration=2.0).
ExoLeg-v0:
  n_envs: 16
  n_timesteps: 60000
  policy: MlpPolicy
  # the observation is constant on the nominal scenario, so only the reward is normalised
  normalize: "dict(norm_obs=False, norm_reward=True)"
  # one-step episodes: gamma and gae_lambda do not matter (every step is terminal)
  n_steps: 16
  batch_size: 64
  n_epochs: 10
  learning_rate: 0.001
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs:
    net_arch: [64, 64]
    log_std_init: -1.0

# Options of `exo-gym train` that are not PPO hyperparameters (rl-zoo3 ignores this section;
# give it the env arguments with --env-kwargs).
exo_gym:
  env_kwargs:              # gymnasium.make("exo_gym:ExoLeg-v0", **env_kwargs); --mode/--controller/--scenario win
    mode: episodic
    controller: smc_irc
    scenario: nominal
  eval_freq: 4096          # environment steps between held-out evaluations
  eval_episodes: 8         # held-out scenario seeds per evaluation
  checkpoint_freq: 8192    # environment steps between checkpoints
  torch_threads: 1
  numba_threads: 2         # threads of the batch kernel (native vec env)
  vec_env: auto            # auto | native | dummy (SB3 DummyVecEnv via make_vec_env)
  time_limit_min: 0        # stop and save after this many minutes (0: no limit)
