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
    exclude: [paper_base, paper_isi_gt, paper_isi_a, paper_full, paper_tp_is]    # the paper's protocol is the paper tier's
    render: [full]
  paper:                      # the paper's budget; at least these four methods
    total_env_steps: 10000000
    seeds: 3
    episodes: 1000
    cells: [base, isi_gt, isi_a, full, paper_base, paper_isi_gt, paper_isi_a, paper_full, paper_tp_is]
    render: [full]
    baselines_from: default   # the scripted policies and planners do not train: the default tier's rows

# simulator steps per second of training, all seeds together, on the 2-core CPU: what the default
# tier's cells took (3 seeds x 5e6 steps over their summary's train_seconds; isi_gt and isi_a ran
# beside other work), and the paper protocol's (a decision every 0.1 s: its Base and Base+ISI(GT)
# 3e7 steps in 0.58 h; its full method 1.9e7 steps in 2.2 h, pre-training included); the plan's
# expected wall time divides by these, by cell name or a cell's `throughput` key, else `default`
throughput: {base: 15000, base_a2c: 36000, isi_gt: 11500, paper_flat: 14500, paper_isi: 4500, paper_full: 2500, default: 5500}

cells:
  base:          {config: configs/variants/base.yaml}
  base_a2c:      {config: configs/variants/base_a2c.yaml}
  isi_gt:        {config: configs/variants/isi_gt.yaml, throughput: isi_gt}
  isi_a:         {config: configs/variants/isi_a.yaml}
  isi_b:         {config: configs/variants/isi_b.yaml}
  isi_c:         {config: configs/variants/isi_c.yaml}
  isi_d:         {config: configs/variants/isi_d.yaml}
  isi_e:         {config: configs/variants/isi_e.yaml}
  isi_a_lstm:    {config: configs/variants/isi_a_lstm.yaml}
  isi_a_tp:      {config: configs/variants/isi_a_tp.yaml}
  isi_a_tpe_is:  {config: configs/variants/isi_a_tpe_is.yaml}
  tp_is:         {config: configs/variants/tp_is.yaml}
  isi_gt_tp_is:  {config: configs/variants/isi_gt_tp_is.yaml}
  full:          {config: configs/variants/full.yaml}
  full_gcn:      {config: configs/variants/full_gcn.yaml}
  full_sage:     {config: configs/variants/full_sage.yaml}
  # trained on the T-junction (the transfer claim compares it with full evaluated there)
  full_t_junction:  {config: configs/variants/full.yaml, overrides: {world.layout: t_junction}}
  base_t_junction:  {config: configs/variants/base.yaml, overrides: {world.layout: t_junction}, throughput: base}
  # the paper's own protocol (configs/paper.yaml: flat input, 0.1 s decisions, lr 1e-4)
  paper_base:    {config: configs/paper.yaml, overrides: {method.isi: none, method.tp: none, method.interactivity: false}, throughput: paper_flat}
  paper_isi_gt:  {config: configs/paper.yaml, overrides: {method.isi: gt, method.tp: none, method.interactivity: false}, throughput: paper_flat}
  paper_full:    {config: configs/paper.yaml}
  paper_isi_a:   {config: configs/paper.yaml, overrides: {method.tp: none, method.interactivity: false}, throughput: paper_isi}
  paper_tp_is:   {config: configs/paper.yaml, overrides: {method.isi: none}, throughput: paper_full}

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
