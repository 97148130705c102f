# Base+ISI(a): separate ISI encoder; policy reads true states in training, inferred at test.
base: ../default.yaml
run:
  name: isi_a
method:
  isi: a
  tp: none
  interactivity: false
