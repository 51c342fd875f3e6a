# SAC (stable-baselines3) on the bar-carrying environments: `tpsm-train --algo sac --env planar`.
# Same layout as configs/ppo.yaml; `hyperparams` are keyword arguments of stable_baselines3.SAC.
algo: sac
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
checkpoint_freq: 5000        # also saves the replay buffer
device: cpu
torch_threads: 1
log_interval: 4              # episodes between log dumps
policy_kwargs:
  net_arch: [64, 64]
hyperparams:
  learning_rate: 3.0e-4
  buffer_size: 100000
  learning_starts: 1000
  batch_size: 128
  tau: 0.005
  gamma: 0.99
  train_freq: 4
  gradient_steps: 2
  ent_coef: auto
planar: {}
puma:
  total_timesteps: 20000
