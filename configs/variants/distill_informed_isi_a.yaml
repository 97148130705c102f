# Base+ISI(a)'s networks distilled from planner_informed (beyond the paper): the policy reads the
# observations and the internal states (true ones in training, the ISI head's inferred ones at
# test, as ISI(a)), and imitates the planner told the true states on the states it visits itself
# (DAgger; docs/distillation.md).
base: ../default.yaml
run:
  name: distill_informed_isi_a
method:
  algo: distill
  isi: a
  tp: none
  interactivity: false
distill:
  teacher: planner_informed
