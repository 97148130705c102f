# The paper's protocol (§VIII-A): 10^7 environment steps, 3 seeds trained side by side.
base: default.yaml
name: paper
total_env_steps: 10000000
num_seeds: 3
pretrain_env_steps: 1000000
eval_episodes: 1000
lr_policy: 1.0e-4        # the paper's rate (§VIII-A) for its 1e7-step budget
