# Base+ISI(GT): true internal states in training and testing (upper bound).
base: ../default.yaml
run:
  name: isi_gt
method:
  isi: gt
  tp: none
  interactivity: false
