# Seconds-long smoke run of the full method: tiny networks, few environments, few updates.
name: smoke
hidden: 16
horizon: 5
num_envs: 8
rollout_len: 16
num_minibatches: 2
update_epochs: 2
total_env_steps: 1024
updates_per_chunk: 4
pretrain_env_steps: 512
pretrain_num_envs: 8
pretrain_rollout_len: 16
pretrain_epochs: 1
eval_episodes: 16
