# Base+ISI(GT)+TP+IS: the full method with true states in training and testing (upper bound).
base: ../default.yaml
run:
  name: isi_gt_tp_is
method:
  isi: gt
  tp: weighted
  interactivity: true
