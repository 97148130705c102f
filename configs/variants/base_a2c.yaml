# Base(A2C): the Base policy trained with advantage actor-critic.
base: ../default.yaml
run:
  name: base_a2c
method:
  algo: a2c
  isi: none
  tp: none
  interactivity: false
