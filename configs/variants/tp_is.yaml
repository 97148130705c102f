# Base+TP+IS: trajectory prediction and interactivity without internal-state inference.
base: ../default.yaml
name: tp_is
isi: none
tp: weighted
interactivity: true
