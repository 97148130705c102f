# Base+ISI(c): separate encoder; the policy reads inferred states in training and testing.
base: ../default.yaml
name: isi_c
isi: c
tp: none
interactivity: false
