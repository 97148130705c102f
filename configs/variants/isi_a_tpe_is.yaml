# Base+ISI(a)+TP(E)+IS: interactivity scores to the policy, unweighted TP loss.
base: ../default.yaml
run:
  name: isi_a_tpe_is
method:
  isi: a
  tp: equal
  interactivity: true
