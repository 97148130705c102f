# Base+ISI(a)+TP+IS: the full method (same as configs/default.yaml).
base: ../default.yaml
run:
  name: full
method:
  isi: a
  tp: weighted
  interactivity: true
