# Planar 2R arm, local model network (LMN): Q = 23 centres, the study's selected value (study.md §7); K-means stops at convergence.
# torchik fit --config configs/planar2r/lmn.yaml
trainer:
  accelerator: cpu  # float64 closed-form fits on ~1000 samples; also MPS has no float64
  max_epochs: 100
model:
  model:
    class_path: torchik.models.lmn.LMN
    init_args:
      n_centers: 23
      fitting: local  # the study's per-cell fit (the class default is "global")
      seed: 0
data:
  robot: planar2r
  seed: 0
  run: 0
