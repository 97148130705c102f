# Base: PPO on the distance-ordered observations, no auxiliary task.
base: ../default.yaml
name: base
isi: none
tp: none
interactivity: false
