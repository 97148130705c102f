# The full method with the ST-SAGE encoder (appendix ablation).
base: ../default.yaml
name: full_sage
encoder: st_sage
