# PUMA 560, K-winner local linear mapping (KSOM): 11×11 = 121 SOM units and K = 4 winners, the study's selection (study.md §7).
# torchik fit --config configs/puma560/ksom.yaml
trainer:
  accelerator: cpu  # float64 closed-form fits on ~1000 samples; also MPS has no float64
  max_epochs: 50
model:
  model:
    class_path: torchik.models.ksom.KSOM
    init_args:
      grid: [11, 11]
      k: 4
      schedule:
        epochs: 50
      seed: 0
data:
  robot: puma560
  seed: 0
  run: 0
