# Base+ISI(e): as (b) with one optimiser on PPO + 0.1 x supervised loss.
base: ../default.yaml
run:
  name: isi_e
method:
  isi: e
  tp: none
  interactivity: false
auxiliary:
  coupled_weight: 0.1
