# Base+ISI(a): separate ISI encoder; policy reads true states in training, inferred at test.
base: ../default.yaml
name: isi_a
isi: a
tp: none
interactivity: false
