# The full method, Base+ISI(a)+TP+IS, sized for a 2-core CPU (one seed, 5e6 simulator steps).
# Where a value differs from the paper the comment says so; results/measurements.md has the
# measurements behind each choice.
run:
  name: default
  updates_per_chunk: 5
  # loggers: [csv, tensorboard]   # metrics also live in TensorBoard / W&B: csv (always), tensorboard, wandb
method:
  algo: ppo
  isi: a
  tp: weighted
  interactivity: true
encoder:
  kind: st_gat
  hidden: 64
policy:
  input: ego_attention      # shared row MLP + the ego's attention (paper: flat)
  decision_interval: 3      # the policy acts every 0.3 s and holds its action (paper: 0.1 s)
ppo:
  total_env_steps: 5000000  # simulator steps (paper: 1e7)
  num_envs: 64
  rollout_len: 128          # decisions per environment per update (38 s of simulated time)
  update_epochs: 4
  num_minibatches: 4
  gamma_per_s: 0.95         # discount per second (0.985 per decision)
  gae_lambda_per_s: 0.85    # GAE trace decay per second (credit over ~4 s)
  bootstrap_truncation: true
  ent_coef: 0.03            # entropy bonus (paper: unstated)
  lr_policy: 1.0e-3         # paper: 1e-4
auxiliary:
  horizon: 10
counterfactual:
  env_steps: 300000
