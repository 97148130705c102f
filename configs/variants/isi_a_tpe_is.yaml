# Base+ISI(a)+TP(E)+IS: interactivity scores to the policy, unweighted TP loss.
base: ../default.yaml
name: isi_a_tpe_is
isi: a
tp: equal
interactivity: true
