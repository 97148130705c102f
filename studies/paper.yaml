# The paper's Section VIII on this world: python study.py --spec studies/paper.yaml --tier default
#
# A cell is one method (a file of configs/variants/, or any config) trained in one world at one
# budget with several seeds, then evaluated on every test condition below that applies to it.
# Tiers set the budget, seeds and scenarios; a tier may restrict the cells it runs.

tiers:
  smoke:                      # the whole machinery in about a minute (part of the test suite)
    base: configs/smoke.yaml
    overrides: {world.n_vehicles: 4, world.n_pedestrians: 2, encoder.hidden: 8, auxiliary.horizon: 3,
                ppo.num_envs: 4, ppo.rollout_len: 8, ppo.num_minibatches: 2, ppo.update_epochs: 1,
                run.updates_per_chunk: 2}
    total_env_steps: 128
    seeds: 1
    episodes: 8
    cells: [base, isi_gt]
    tests: [p_sweep]
    baselines: [always_go]
    render: [isi_gt]
  default:                    # every method of the paper at 5e6 steps, 3 seeds, 1000 scenarios
    total_env_steps: 5000000
    seeds: 3
    episodes: 1000
    exclude: [paper_base, paper_isi_gt, paper_isi_a, paper_full, paper_tp_is,     # the paper's protocol is the paper tier's
              paper_isi_b, paper_isi_c, paper_isi_d, paper_isi_e]
    render: [full]
  paper:                      # the paper's budget; at least these four methods
    total_env_steps: 10000000
    seeds: 3
    episodes: 1000
    cells: [base, isi_gt, isi_a, full, paper_base, paper_isi_gt, paper_isi_a, paper_full, paper_tp_is,
            paper_isi_b, paper_isi_c, paper_isi_d, paper_isi_e]
    render: [full]
    baselines_from: default   # the scripted policies and planners do not train: the default tier's rows

# simulator steps per second of training, all seeds together, on the 2-core CPU: what the default
# tier's cells took (3 seeds x 5e6 steps over their summary's train_seconds; isi_gt and isi_a ran
# beside other work), and the paper protocol's (a decision every 0.1 s: its Base and Base+ISI(GT)
# 3e7 steps in 0.58 h; its Base+ISI(a) 3e7 steps in 2.0 h beside other work; its full method 1.9e7
# steps in 2.2 h, pre-training included); the plan's expected wall time divides by these, by cell
# name or a cell's `throughput` key, else `default`
throughput: {base: 15000, base_a2c: 36000, isi_gt: 11500, paper_flat: 14500, paper_isi: 4200, paper_full: 2500, distill_motion: 3000, default: 5500}

# in this order the cells train and are the rows of the report's tables (a T-junction cell's in its own table)
cells:
  base:          {config: configs/variants/base.yaml}
  base_a2c:      {config: configs/variants/base_a2c.yaml}
  isi_a:         {config: configs/variants/isi_a.yaml}
  isi_b:         {config: configs/variants/isi_b.yaml}
  isi_c:         {config: configs/variants/isi_c.yaml}
  isi_d:         {config: configs/variants/isi_d.yaml}
  isi_e:         {config: configs/variants/isi_e.yaml}
  isi_a_lstm:    {config: configs/variants/isi_a_lstm.yaml}
  isi_a_tp:      {config: configs/variants/isi_a_tp.yaml}
  isi_a_tpe_is:  {config: configs/variants/isi_a_tpe_is.yaml}
  tp_is:         {config: configs/variants/tp_is.yaml}
  full:          {config: configs/variants/full.yaml}
  isi_gt:        {config: configs/variants/isi_gt.yaml, throughput: isi_gt}
  isi_gt_tp_is:  {config: configs/variants/isi_gt_tp_is.yaml}
  full_gcn:      {config: configs/variants/full_gcn.yaml}
  full_sage:     {config: configs/variants/full_sage.yaml}
  # trained on the T-junction (the transfer claim compares it with full evaluated there)
  full_t_junction:  {config: configs/variants/full.yaml, overrides: {world.layout: t_junction}}
  base_t_junction:  {config: configs/variants/base.yaml, overrides: {world.layout: t_junction}, throughput: base}
  # beyond the paper: the networks of Base and Base+ISI(a) distilled from planner_informed on the
  # states they visit (docs/distillation.md): what the architecture can represent
  distill_informed:       {config: configs/variants/distill_informed.yaml}
  distill_informed_isi_a: {config: configs/variants/distill_informed_isi_a.yaml}
  # ... and Base's network distilled from planner_motion, the teacher that reads the motion alone
  # (2e6 steps per seed: a fifth of the paper's 1e7, so that PPO started from it stays within it)
  distill_motion:         {config: configs/variants/distill_motion.yaml, throughput: distill_motion, budget: 0.4}
  # ... the same at the tier's whole budget (5e6 steps per seed)
  distill_motion_long:    {config: configs/variants/distill_motion.yaml, throughput: distill_motion}
  # ... and Base's network distilled from planner_informed with the cross-entropy of the teacher's
  # critical decisions (exactly one of going and holding safe in its lookahead) weighted 5 against 1
  distill_informed_critical: {config: configs/variants/distill_informed.yaml, overrides: {distill.critical_weight: 5.0}}
  # ... and Base's network 4x as wide (encoder.hidden 256 against 64) distilled from planner_informed:
  # whether the width bounds what the student represents
  distill_informed_wide: {config: configs/variants/distill_informed.yaml, overrides: {encoder.hidden: 256}}
  # ... and Base's network reading each vehicle's distance and time to the ego's path and the ego's
  # distance to it (policy.conflict_inputs, nets/conflict.py), distilled from planner_informed:
  # whether the timing of a gap, given directly, is what the student lacks
  distill_informed_conflict: {config: configs/variants/distill_informed.yaml, overrides: {policy.conflict_inputs: true}}
  # ... and Base's network distilled from planner_informed with four times the passes over each
  # batch (ppo.update_epochs 16 against 4): whether the gradient steps bound the imitation
  distill_informed_epochs16: {config: configs/variants/distill_informed.yaml, overrides: {ppo.update_epochs: 16}}
  # ... and Base's network distilled from planner_informed on DAgger's aggregated data: each update
  # also fits the labelled segments of the three updates before it (distill.replay_segments 4 against 1)
  distill_informed_replay4: {config: configs/variants/distill_informed.yaml, overrides: {distill.replay_segments: 4}}
  # Base trained by PPO from the distilled student's networks (its inputs, losses and reward the paper's)
  base_from_distill_motion: {config: configs/variants/base.yaml, start_from: distill_motion, throughput: base}
  # ... the same with the paper's entropy coefficient (0.01 against the default config's 0.03)
  base_from_distill_motion_ent001: {config: configs/variants/base.yaml, start_from: distill_motion, throughput: base,
                                    overrides: {ppo.ent_coef: 0.01}}
  # Base by PPO with a decaying imitation term: the cross-entropy to planner_informed's labels of
  # its own rollouts, weight 1 falling to 0 over the first half of the updates (its inputs, reward
  # and PPO the paper's)
  base_imitation_informed: {config: configs/variants/base.yaml, overrides: {distill.imitation_coef: 1.0,
                            distill.imitation_fraction: 0.5}}
  # ... the same with the teacher's critical decisions weighted 5 against 1 in the imitation term
  base_imitation_critical: {config: configs/variants/base.yaml, overrides: {distill.imitation_coef: 1.0,
                            distill.imitation_fraction: 0.5, distill.critical_weight: 5.0}}
  # Base with a privileged critic: its value function also reads the true internal states in
  # training (asymmetric actor-critic); the actor reads what Base's does
  base_privileged_critic: {config: configs/variants/base.yaml, overrides: {policy.privileged_critic: true},
                           throughput: base}
  # Base+ISI(c) (its policy trains on inferred states; one of its three seeds stuck) with the privileged critic
  isi_c_privileged_critic: {config: configs/variants/isi_c.yaml, overrides: {policy.privileged_critic: true}}
  # Base+TP+IS (one of its three seeds stuck) with the privileged critic
  tp_is_privileged_critic: {config: configs/variants/tp_is.yaml, overrides: {policy.privileged_critic: true}}
  # Base with the actor's learning rate of the PPO anchors (CleanRL, PureJaxRL: 2.5e-4; the default config's 1e-3)
  base_lr_policy_2.5e-4: {config: configs/variants/base.yaml, overrides: {ppo.lr_policy: 2.5e-4}, throughput: base}
  # Base told the time: its policy reads the seconds since the episode began over the 25 s limit, and a
  # time-out ends the return instead of bootstrapping it (the finite-horizon task the metric scores)
  base_time_aware: {config: configs/variants/base.yaml, overrides: {policy.time_input: true,
                    ppo.bootstrap_truncation: false}, throughput: base}
  # the same with a discount of 0.99 per second (default 0.95): a second saved is worth 1 % of the
  # goal's reward instead of 5 %, so a risky gap pays less
  base_time_aware_g099: {config: configs/variants/base.yaml, overrides: {policy.time_input: true,
                         ppo.bootstrap_truncation: false, ppo.gamma_per_s: 0.99}, throughput: base}
  # Base held to a collision budget of 0.02 per training episode (reward-constrained PPO: a
  # Lagrange multiplier priced into a collision's reward, ppo.lagrangian)
  base_lagrangian: {config: configs/variants/base.yaml, overrides: {ppo.lagrangian: true}, throughput: base}
  # Base+ISI(GT) told the clock with a discount of 0.99 per second: whether a policy told the true
  # intentions takes the gaps a cautious Base passes up
  isi_gt_time_aware_g099: {config: configs/variants/isi_gt.yaml, overrides: {policy.time_input: true,
                           ppo.bootstrap_truncation: false, ppo.gamma_per_s: 0.99}, throughput: isi_gt}
  # Base with an entropy bonus falling linearly from 0.03 to 0 over the run (default: 0.03 throughout)
  base_ent_linear: {config: configs/variants/base.yaml, overrides: {ppo.ent_schedule: linear,
                    ppo.ent_coef_end: 0.0}, throughput: base}
  # Base trained in the hardest world, p(Aggressive) 0.9: from scratch, and started from base's
  # networks (trained at 0.5; 1e7 steps in all), a warm start from an easier world
  base_p09:           {config: configs/variants/base.yaml, overrides: {world.env.p_aggressive: 0.9}, throughput: base}
  base_p09_from_base: {config: configs/variants/base.yaml, overrides: {world.env.p_aggressive: 0.9}, start_from: base,
                       throughput: base}
  # ... and from scratch with the decaying imitation term of planner_informed (in that world)
  base_p09_imitation: {config: configs/variants/base.yaml, overrides: {world.env.p_aggressive: 0.9,
                       distill.imitation_coef: 1.0, distill.imitation_fraction: 0.5}}
  # the paper's own protocol (configs/paper.yaml: flat input, 0.1 s decisions, lr 1e-4)
  paper_base:    {config: configs/paper.yaml, overrides: {method.isi: none, method.tp: none, method.interactivity: false}, throughput: paper_flat}
  paper_isi_gt:  {config: configs/paper.yaml, overrides: {method.isi: gt, method.tp: none, method.interactivity: false}, throughput: paper_flat}
  paper_isi_a:   {config: configs/paper.yaml, overrides: {method.tp: none, method.interactivity: false}, throughput: paper_isi}
  paper_full:    {config: configs/paper.yaml}
  paper_tp_is:   {config: configs/paper.yaml, overrides: {method.isi: none}, throughput: paper_full}
  paper_isi_b:   {config: configs/paper.yaml, overrides: {method.isi: b, method.tp: none, method.interactivity: false}, throughput: paper_isi}
  paper_isi_c:   {config: configs/paper.yaml, overrides: {method.isi: c, method.tp: none, method.interactivity: false}, throughput: paper_isi}
  paper_isi_d:   {config: configs/paper.yaml, overrides: {method.isi: d, method.tp: none, method.interactivity: false}, throughput: paper_isi}
  paper_isi_e:   {config: configs/paper.yaml, overrides: {method.isi: e, method.tp: none, method.interactivity: false}, throughput: paper_isi}

# test conditions; each cell is evaluated on those that apply to it (a trait flip needs a policy
# that reads inferred states, an intention flip one that reads any; a T-junction cell is tested
# on its own layout)
tests:
  p_sweep:        {p_aggressive: [0.5, 0.7, 0.9]}
  cons2aggr:      {p_aggressive: [0.5], manipulate: cons2aggr}
  aggr2cons:      {p_aggressive: [0.5], manipulate: aggr2cons}
  yield2not:      {p_aggressive: [0.5], manipulate: yield2not}   # the intention read (true or inferred) flipped;
  not2yield:      {p_aggressive: [0.5], manipulate: not2yield}   # planner_informed is told the same flips
  no_pedestrians: {p_aggressive: [0.5, 0.7, 0.9], pedestrians: false}
  t_junction:     {p_aggressive: [0.5, 0.7, 0.9], layout: t_junction}

# scripted policies and planners, rows of the same tables (on the four-way, and the T-junction)
baselines: [always_go, always_wait, gap, planner_blind, planner_knows_trait, planner_knows_intention,
            planner_motion, planner_motion_prior, planner_informed]

# The paper's claims, each judged by the report on the finished cells, in this order
# (jaxnav/study/claims.py; docs/study.md describes the kinds and their keys, docs/extending.md
# how to add a claim). An entry: the claim's short name, the paper's words, a kind of comparison
# and its cells; unless an entry says otherwise, the test condition is p_sweep, p(Aggressive) 0.5
# and the metric completion_rate. `why_not` is the likely reason the report gives where the claim
# is not shown; `opposite` where the reverse is shown. `section: intention` puts a verdict in the
# report's intention section (beyond the paper).
claims:
  - name: ISI(a) +76.9 % over Base
    paper: Base+ISI(a) improves the average completion rate by 76.9 % over Base
    kind: pair
    a: isi_a
    b: base
    size: 0.769            # +76.9 % relative to Base; holds from half that gain on
    opposite: Base is better
    why_not: &observable >-
      in this world the observed motion reveals the internal states (planner_motion, a Bayes
      filter on the motion, drives about as well as planner_informed), so labels speed learning
      more than they inform the policy
  - name: ISI(a) best of the five variants
    paper: Base+ISI(a) performs the best among the five variants
    kind: family
    a: isi_a
    others: [isi_b, isi_c, isi_d, isi_e]
    why_not: *observable
  - name: ISI(a) beats ISI(a)-LSTM
    paper: Base+ISI(a) outperforms Base+ISI(a)-LSTM by a large margin (completion and inference)
    kind: pair
    a: isi_a
    b: isi_a_lstm
    why_not: *observable
  - name: ISI(a) infers better than ISI(a)-LSTM
    paper: '... and in internal state inference'
    kind: pair
    a: isi_a
    b: isi_a_lstm
    metric: trait_acc
    why_not: a per-agent LSTM reads a driver's own motion, which carries most of the trait's evidence here
  - name: ISI(a) beats ISI(b)
    paper: a separate ISI encoder (a) performs better than one shared with the policy (b)
    kind: pair
    a: isi_a
    b: isi_b
    why_not: *observable
  - name: ISI(c) beats ISI(d)
    paper: the same holds for (c) against (d)
    kind: pair
    a: isi_c
    b: isi_d
    why_not: *observable
  - name: ISI(a) beats ISI(c)
    paper: ground-truth states as the policy's training input (a) beat inferred ones (c), at comparable ISI accuracy
    kind: pair
    a: isi_a
    b: isi_c
    why_not: *observable
  - name: ISI(e) minor
    paper: Base+ISI(e) outperforms Base only slightly, and its ISI accuracy is much worse than the others'
    kind: conditions
    compare:
      - {a: isi_e, b: base, expect: not_worse, otherwise: ISI(e) is worse than Base}
      - {a: isi_e, b: isi_a, metric: trait_acc, expect: worse, required: true,
         otherwise: "the coupled loss's inference is not shown worse"}
  - name: TP adds to ISI(a)
    paper: adding TP to Base+ISI(a) increases completion
    kind: pair
    a: isi_a_tp
    b: isi_a
    why_not: *observable
  - name: TP improves inference
    paper: TP enhances trait and intention inference
    kind: pair
    a: isi_a_tp
    b: isi_a
    metric: trait_acc
    why_not: the trait shows in a driver's own speed and gap, which the ISI loss alone already reads
  - name: IS adds
    paper: adding interactivity estimation leads to further improvement
    kind: pair
    a: full
    b: isi_a_tp
    why_not: *observable
  - name: Interactivity weighting beats TP(E)
    paper: the interactivity-weighted TP loss beats the equally weighted one
    kind: pair
    a: full
    b: isi_a_tpe_is
    why_not: *observable
  - name: ISI adds beside TP+IS
    paper: Base+ISI(a)+TP+IS beats Base+TP+IS
    kind: pair
    a: full
    b: tp_is
    why_not: *observable
  # the same claims under the paper's own protocol (configs/paper.yaml), judged on the paper tier's cells
  - name: ISI(a) +76.9 % over Base, the paper's protocol
    section: paper_protocol
    paper: Base+ISI(a) improves the average completion rate by 76.9 % over Base
    kind: pair
    a: paper_isi_a
    b: paper_base
    size: 0.769
    opposite: Base is better
    why_not: *observable
  - name: ISI(a) best of the five variants, the paper's protocol
    section: paper_protocol
    paper: Base+ISI(a) performs the best among the five variants
    kind: family
    a: paper_isi_a
    others: [paper_isi_b, paper_isi_c, paper_isi_d, paper_isi_e]
    why_not: *observable
  - name: ISI(a) beats ISI(b), the paper's protocol
    section: paper_protocol
    paper: a separate ISI encoder (a) performs better than one shared with the policy (b)
    kind: pair
    a: paper_isi_a
    b: paper_isi_b
    why_not: *observable
  - name: ISI(c) beats ISI(d), the paper's protocol
    section: paper_protocol
    paper: the same holds for (c) against (d)
    kind: pair
    a: paper_isi_c
    b: paper_isi_d
    why_not: *observable
  - name: ISI(a) beats ISI(c), the paper's protocol
    section: paper_protocol
    paper: ground-truth states as the policy's training input (a) beat inferred ones (c), at comparable ISI accuracy
    kind: pair
    a: paper_isi_a
    b: paper_isi_c
    why_not: *observable
  - name: ISI adds beside TP+IS, the paper's protocol
    section: paper_protocol
    paper: Base+ISI(a)+TP+IS beats Base+TP+IS
    kind: pair
    a: paper_full
    b: paper_tp_is
    why_not: *observable
  - name: Time-outs dominate the non-ISI failures at p 0.9, the paper's protocol
    section: paper_protocol
    paper: at p(Aggressive) 0.9 most failures of the methods without ISI(a) are time-outs
    kind: dominates
    cells: [paper_base, paper_tp_is]
    metric: timeout_rate
    over: collision_rate
    p: 0.9
    why_not: collisions are the larger share for some of them
  - name: Learning faster and more stable with ISI
    paper: policy learning is faster and more stable with internal state inference
    kind: learning
    a: [isi_a, full]
    b: [base, tp_is]
    a_name: ISI
    b_name: without
    opposite: the non-ISI methods learn faster
  - name: ISI gain grows with p(Aggressive)
    paper: the ISI gain is largest in environments with more aggressive drivers
    kind: growth
    a: isi_a
    b: base
    p: [0.5, 0.9]
    label: ISI(a) − Base
    opposite: the gain shrinks
    why_not: *observable
  - name: Time-outs dominate the non-ISI failures at p 0.9
    paper: at p(Aggressive) 0.9 most failures of the methods without ISI(a) are time-outs
    kind: dominates
    cells: [base, base_a2c, tp_is]
    metric: timeout_rate
    over: collision_rate
    p: 0.9
    why_not: collisions are the larger share for some of them
  - name: 'Cons→Aggr: fewer collisions, more time-outs'
    paper: Cons. to Aggr. lowers the collision rate and raises the timeout rate
    kind: shift
    cell: full
    test: cons2aggr
    expect: {collision_rate: lower, timeout_rate: higher}
  - name: 'Aggr→Cons: more collisions, fewer time-outs'
    paper: Aggr. to Cons. raises the collision rate and slightly lowers the timeout rate
    kind: shift
    cell: full
    test: aggr2cons
    expect: {collision_rate: higher, timeout_rate: lower}
  - name: No pedestrians → higher completion for every method
    paper: without pedestrians the completion rate is higher for every method
    kind: every
    test: no_pedestrians
    expect: higher
    phrase: without pedestrians
    why_not: pedestrians here cross once per episode and rarely block the turn
  - name: GAT beats GCN / SAGE
    paper: ST-GAT achieves the best performance (no significant gap between the GNNs)
    kind: best             # like the paper's Fig. 11: completion averaged over p 0.5 / 0.7 / 0.9
    cell: full
    others: {full_gcn: GCN, full_sage: SAGE}
    winner: ST-{}
    why_not: GAT is not the best by mean; the paper too saw no significant gap
  - name: Transfer ≈ trained on the T-junction
    paper: the policy trained on the four-way and tested on the T-junction is comparable to one trained there
    kind: transfer         # the paper's method decides; Base's pair alone gives at most partly
    pairs: [[full, full_t_junction], [base, base_t_junction]]
    test: t_junction
  # the intention flips (beyond the paper): does the policy shift as a driver told them would?
  - name: 'Yield to Not Yield: fewer collisions, more time-outs'
    paper: &told a driver told the flipped intentions would shift so
    section: intention
    kind: shift
    cell: full
    test: yield2not
    expect: {collision_rate: lower, timeout_rate: higher}
    reference: planner_informed
  - name: 'Not Yield to Yield: more collisions, fewer time-outs'
    paper: *told
    section: intention
    kind: shift
    cell: full
    test: not2yield
    expect: {collision_rate: higher, timeout_rate: lower}
    reference: planner_informed
