# Base+ISI(d): as (c) but with the encoder shared by the policy.
base: ../default.yaml
name: isi_d
isi: d
tp: none
interactivity: false
