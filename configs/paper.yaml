# The paper's protocol (§VIII-A): 10^7 environment steps, 3 seeds trained side by side,
# a policy that acts at every 0.1 s simulator step and the paper's learning rates. The paper
# does not state the discount or GAE lambda; these are PPO's usual 0.99 / 0.95 per 0.1 s step.
base: default.yaml
run:
  name: paper
  num_seeds: 3
  eval_episodes: 1000
policy:
  input: flat              # the paper's ordered rows, flattened
  decision_interval: 1
ppo:
  total_env_steps: 10000000
  gamma_per_s: 0.9043820750088043       # 0.99 per 0.1 s step
  gae_lambda_per_s: 0.5987369392383789  # 0.95 per 0.1 s step
  lr_policy: 1.0e-4        # the paper's rate (§VIII-A)
  ent_coef: 0.01           # the paper does not state it: PPO's usual
counterfactual:
  env_steps: 1000000
