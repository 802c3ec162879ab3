# PUMA 560, counterpropagation (CP): 16×16 = 256 SOM units, the study's selection (study.md §7); one epoch per step.
# torchik fit --config configs/puma560/cp.yaml
trainer:
  accelerator: cpu  # float64 closed-form fits on ~1000 samples; also MPS has no float64
  max_epochs: 50
model:
  model:
    class_path: torchik.models.cp.CP
    init_args:
      grid: [16, 16]
      schedule:
        epochs: 50
      seed: 0
data:
  robot: puma560
  seed: 0
  run: 0
