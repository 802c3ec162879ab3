# Motoman HP6, K-winner local linear mapping (KSOM): 6×6 = 36 SOM units and K = 16 winners, the study's selection (study.md §7).
# torchik fit --config configs/hp6/ksom.yaml
trainer:
  accelerator: cpu  # float64 closed-form fits on ~1000 samples; also MPS has no float64
  max_epochs: 50
model:
  model:
    class_path: torchik.models.ksom.KSOM
    init_args:
      grid: [6, 6]
      k: 16
      schedule:
        epochs: 50
      seed: 0
data:
  robot: hp6
  seed: 0
  run: 0
