# The full method with the ST-GCN encoder (appendix ablation).
base: ../default.yaml
name: full_gcn
encoder: st_gcn
