# Tolerance gate (python -m pipelines.check): recompute the comparison of the paper scenario and
# compare it with the golden file; gate.mode=golden rewrites the golden file (make golden only).
defaults:
  - compare
  - _self_

gate:
  golden: tests/golden/paper_metrics.json   # relative to the repository root
  mode: check                               # check | golden

hydra:
  run:
    dir: .
