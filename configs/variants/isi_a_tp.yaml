# Base+ISI(a)+TP: with-ego trajectory prediction, equal weights, no interactivity.
base: ../default.yaml
name: isi_a_tp
isi: a
tp: equal
interactivity: false
