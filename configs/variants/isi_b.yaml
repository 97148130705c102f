# Base+ISI(b): as (a) but the policy shares the ISI encoder (both losses reach it).
base: ../default.yaml
run:
  name: isi_b
method:
  isi: b
  tp: none
  interactivity: false
