# Base+ISI(b): as (a) but the policy shares the ISI encoder (both losses reach it).
base: ../default.yaml
name: isi_b
isi: b
tp: none
interactivity: false
