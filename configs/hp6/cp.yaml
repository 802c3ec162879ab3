# Motoman HP6, counterpropagation (CP): 13×13 = 169 SOM units, the study's selection (study.md §7); one epoch per step.
# torchik fit --config configs/hp6/cp.yaml
trainer:
  accelerator: cpu  # float64 closed-form fits on ~1000 samples; also MPS has no float64
  max_epochs: 50
model:
  model:
    class_path: torchik.models.cp.CP
    init_args:
      grid: [13, 13]
      schedule:
        epochs: 50
      seed: 0
data:
  robot: hp6
  seed: 0
  run: 0
