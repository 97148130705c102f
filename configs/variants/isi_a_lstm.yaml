# Base+ISI(a)-LSTM: ISI(a) with a per-agent LSTM instead of the graph encoder.
base: ../default.yaml
run:
  name: isi_a_lstm
method:
  isi: a
  tp: none
  interactivity: false
encoder:
  kind: lstm
