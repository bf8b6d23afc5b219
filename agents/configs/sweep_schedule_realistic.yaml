# exo-gym sweep: the schedule target (a schedule policy with >= 10 % lower mean J than the best
# fixed gains from `tune`, on 100 held-out `realistic` seeds).  Every trial is
#   exo-gym train --mode schedule --controller smc_irc --scenario realistic --set ... (the search)
# warm-started at the tuned gains (env_kwargs.gains: the untrained policy plays them).
# Needs the tuning result first (docs/results.md, target 2):
#   exo-gym tune --controller smc_irc --params lam,K,phi,wn,zeta --objective j --weights 1,0.02,0 \
#       --rmse-max none --scenario realistic --seeds 16 --method de --seed 0 --budget 12000 \
#       --out runs/tune-j-smc_irc-lam_K_phi_wn_zeta-realistic-0
# Run:  exo-gym sweep --config agents/configs/sweep_schedule_realistic.yaml --time-budget-s 1900
name: schedule-realistic
train:
  mode: schedule
  controller: smc_irc
  scenario: realistic
  timesteps: 8000000          # per trial: ASHA's max_t
  n_envs: 16
  # config: agents/configs/schedule.yaml is the default of mode schedule (params lam,K,phi,wn,zeta, w_ci 0.02)
  set:
    env_kwargs.gains: runs/tune-j-smc_irc-lam_K_phi_wn_zeta-realistic-0/result.json
    eval_freq: 250000         # ASHA sees a trial at every held-out evaluation
    eval_episodes: 16
    checkpoint_freq: 500000
search:
  learning_rate: {loguniform: [3.0e-4, 2.0e-3]}
  n_epochs: {choice: [5, 10]}
  gamma: {choice: [0.95, 0.98]}
  policy_kwargs.log_std_init: {choice: [-2.5, -2.0, -1.5]}
  env_kwargs.per_joint: {choice: [false, true]}     # the gain set: shared by the joints, or one per joint
  seed: {randint: [0, 999]}
scheduler:
  type: asha
  grace_period: 1000000
  reduction_factor: 3
num_samples: 6
resources: {cpu: 1}
max_concurrent: 2
seed: 0
evaluation:
  top_k: 3
  episodes: 100
  seed: 0
  tuned: runs/tune-j-smc_irc-lam_K_phi_wn_zeta-realistic-0/result.json
  target: 0.10
