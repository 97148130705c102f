# The full method, Base+ISI(a)+TP+IS, sized for a 2-core CPU (about 15 minutes for one seed).
# The learner's settings were chosen by measurement (docs/training.md, "Choosing the defaults").
name: default
algo: ppo
isi: a
encoder: st_gat
tp: weighted
interactivity: true
hidden: 64
policy_input: ego_attention  # shared row MLP + the ego's attention (paper: flat; measured in docs/training.md)
horizon: 10
num_envs: 64              # 64 x 128 measured against 128 x 64, 256 x 32, 32 x 256 (docs/training.md)
rollout_len: 128          # decisions per environment per update (38 s of simulated time)
decision_interval: 3      # the policy acts every 0.3 s and holds its action
gamma_per_s: 0.95         # discount per second (0.985 per decision)
gae_lambda_per_s: 0.85    # GAE trace decay per second (credit over ~4 s)
bootstrap_truncation: true
update_epochs: 4          # 4 x 4 measured against 2 x 4, 8 x 4, 4 x 8 (docs/training.md)
num_minibatches: 4
total_env_steps: 5000000  # simulator steps (paper: 1e7; the ego-attention learner is near its plateau by 5e6)
pretrain_env_steps: 300000
updates_per_chunk: 5
ent_coef: 0.03            # entropy bonus (0.01 leaves some seeds waiting for ever; docs/training.md)
lr_policy: 1.0e-3         # paper: 1e-4; 1e-3 learns within this CPU budget (3e-4 measured slower)
