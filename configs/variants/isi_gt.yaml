# Base+ISI(GT): true internal states in training and testing (upper bound).
base: ../default.yaml
name: isi_gt
isi: gt
tp: none
interactivity: false
