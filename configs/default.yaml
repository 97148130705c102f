# The full method, Base+ISI(a)+TP+IS, sized for a 2-core CPU (about 15 minutes).
name: default
algo: ppo
isi: a
encoder: st_gat
tp: weighted
interactivity: true
hidden: 64
horizon: 10
num_envs: 64
rollout_len: 128
update_epochs: 4
num_minibatches: 4
total_env_steps: 2000000
pretrain_env_steps: 300000
updates_per_chunk: 5
lr_policy: 1.0e-3        # paper: 1e-4 over 1e7 steps; 1e-3 learns within this 2e6-step CPU budget
