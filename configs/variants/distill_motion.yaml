# Base's network distilled from planner_motion (beyond the paper): the policy reads the
# observations only, and imitates the planner that reads every driver's internal state from its
# motion alone (a Bayes filter; no true internal state) on the states it visits itself (DAgger;
# docs/distillation.md). The teacher sees no more than the student could: a student short of it
# names the network, not the information.
base: ../default.yaml
run:
  name: distill_motion
method:
  algo: distill
  isi: none
  tp: none
  interactivity: false
distill:
  teacher: planner_motion
