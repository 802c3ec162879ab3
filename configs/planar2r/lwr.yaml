# Planar 2R arm, locally weighted regression (LWR): weight cutoff w_cut = 0 (keep every sample), weighted fit (Schaal); lazy: one step stores the data.
# torchik fit --config configs/planar2r/lwr.yaml
trainer:
  accelerator: cpu  # float64 closed-form fits on ~1000 samples; also MPS has no float64
  max_epochs: 1
model:
  model:
    class_path: torchik.models.lwr.LWR
    init_args:
      cutoff: 0.0
      bandwidth_factor: 1.0  # the study's bandwidth (the class default is 0.1)
      weighted: true
data:
  robot: planar2r
  seed: 0
  run: 0
