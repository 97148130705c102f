# Base's network distilled from planner_informed (beyond the paper): the policy reads the
# observations only, and imitates the planner told the true states on the states it visits itself
# (DAgger; docs/distillation.md). What Base's network can represent of the planner's driving.
base: ../default.yaml
run:
  name: distill_informed
method:
  algo: distill
  isi: none
  tp: none
  interactivity: false
distill:
  teacher: planner_informed
