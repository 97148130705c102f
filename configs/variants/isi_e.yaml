# Base+ISI(e): as (b) with one optimiser on PPO + 0.1 x supervised loss.
base: ../default.yaml
name: isi_e
isi: e
tp: none
interactivity: false
coupled_aux_weight: 0.1
