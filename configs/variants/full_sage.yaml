# The full method with the ST-SAGE encoder (appendix ablation).
base: ../default.yaml
run:
  name: full_sage
encoder:
  kind: st_sage
