# The full method with the ST-GCN encoder (appendix ablation).
base: ../default.yaml
run:
  name: full_gcn
encoder:
  kind: st_gcn
