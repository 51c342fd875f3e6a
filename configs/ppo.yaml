# PPO (stable-baselines3) on the bar-carrying environments: `tpsm-train --algo ppo --env planar`.
# Top-level keys are the run's (see baselines.train.RUN_KEYS); `hyperparams` are keyword
# arguments of stable_baselines3.PPO; a `planar:` or `puma:` section overrides any key for
# that environment. Command-line overrides: --set learning_rate=3e-4 n_steps=1024.
algo: ppo
policy: MlpPolicy
total_timesteps: 200000
n_envs: 4
seed: 0
action_mode: speed
backend: auto
max_episode_steps: null      # null: the registered 1000 steps (20 s)
env_kwargs: {}               # e.g. {disturbance_amplitude: 2.0}
eval_freq: 20000             # timesteps between evaluations (model and analytic, same episodes)
eval_episodes: 3
eval_seed: 10000
checkpoint_freq: 20000       # timesteps between checkpoints (resume with --resume)
device: cpu
torch_threads: 1
log_interval: 1
policy_kwargs:
  net_arch: [64, 64]
hyperparams:
  learning_rate: 3.0e-4
  n_steps: 512               # per environment: rollouts of 4 x 512 = 2048 steps
  batch_size: 256
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
planar: {}
puma:
  total_timesteps: 100000
