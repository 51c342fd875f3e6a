# TD3 (stable-baselines3) on the bar-carrying environments: `tpsm-train --algo td3 --env planar`.
# Same layout as configs/ppo.yaml; `hyperparams` are keyword arguments of stable_baselines3.TD3
# (action_noise given as {type: normal | ornstein_uhlenbeck, sigma: S}).
algo: td3
policy: MlpPolicy
total_timesteps: 30000
n_envs: 1
seed: 0
action_mode: speed
backend: auto
max_episode_steps: null
env_kwargs: {}
eval_freq: 5000
eval_episodes: 3
eval_seed: 10000
checkpoint_freq: 5000
device: cpu
torch_threads: 1
log_interval: 4
policy_kwargs:
  net_arch: [64, 64]
hyperparams:
  learning_rate: 1.0e-3
  buffer_size: 100000
  learning_starts: 1000
  batch_size: 128
  tau: 0.005
  gamma: 0.99
  train_freq: 4
  gradient_steps: 2
  policy_delay: 2
  action_noise: {type: normal, sigma: 0.1}
planar: {}
puma:
  total_timesteps: 20000
