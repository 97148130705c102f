# Base+ISI(a)+TP+IS: the full method (same as configs/default.yaml).
base: ../default.yaml
name: full
isi: a
tp: weighted
interactivity: true
