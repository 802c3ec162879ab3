# Planar 2R arm, K-winner local linear mapping (KSOM): 23×23 = 529 SOM units and K = 100 winners, the study's selection (study.md §7).
# torchik fit --config configs/planar2r/ksom.yaml
trainer:
  accelerator: cpu  # float64 closed-form fits on ~1000 samples; also MPS has no float64
  max_epochs: 50
model:
  model:
    class_path: torchik.models.ksom.KSOM
    init_args:
      grid: [23, 23]
      k: 100
      schedule:
        epochs: 50
      seed: 0
data:
  robot: planar2r
  seed: 0
  run: 0
