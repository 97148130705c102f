# Base: PPO on the distance-ordered observations, no auxiliary task.
base: ../default.yaml
run:
  name: base
method:
  isi: none
  tp: none
  interactivity: false
