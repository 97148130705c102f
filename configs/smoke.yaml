# Seconds-long smoke run of the full method: tiny networks, few environments, few updates.
run:
  name: smoke
  updates_per_chunk: 4
  eval_episodes: 16
encoder:
  hidden: 16
ppo:
  num_envs: 8
  rollout_len: 16
  num_minibatches: 2
  update_epochs: 2
  total_env_steps: 1024
auxiliary:
  horizon: 5
counterfactual:
  env_steps: 512
  num_envs: 8
  rollout_len: 16
  epochs: 1
