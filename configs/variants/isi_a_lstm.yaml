# Base+ISI(a)-LSTM: ISI(a) with a per-agent LSTM instead of the graph encoder.
base: ../default.yaml
name: isi_a_lstm
isi: a
encoder: lstm
tp: none
interactivity: false
