# Base+ISI(c): separate encoder; the policy reads inferred states in training and testing.
base: ../default.yaml
run:
  name: isi_c
method:
  isi: c
  tp: none
  interactivity: false
