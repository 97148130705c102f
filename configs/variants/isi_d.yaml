# Base+ISI(d): as (c) but with the encoder shared by the policy.
base: ../default.yaml
run:
  name: isi_d
method:
  isi: d
  tp: none
  interactivity: false
