# Base+ISI(a)+TP: with-ego trajectory prediction, equal weights, no interactivity.
base: ../default.yaml
run:
  name: isi_a_tp
method:
  isi: a
  tp: equal
  interactivity: false
