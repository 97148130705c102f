# Base+TP+IS: trajectory prediction and interactivity without internal-state inference.
base: ../default.yaml
run:
  name: tp_is
method:
  isi: none
  tp: weighted
  interactivity: true
