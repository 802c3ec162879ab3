# PUMA 560, RBF network (RBFN): Q = 88 centres, the study's selected value (study.md §7); K-means stops at convergence.
# torchik fit --config configs/puma560/rbfn.yaml
trainer:
  accelerator: cpu  # float64 closed-form fits on ~1000 samples; also MPS has no float64
  max_epochs: 100
model:
  model:
    class_path: torchik.models.rbfn.RBFN
    init_args:
      n_centers: 88
      width_factor: 1.0  # the study's width rule (the class default is 2.0)
      seed: 0
data:
  robot: puma560
  seed: 0
  run: 0
