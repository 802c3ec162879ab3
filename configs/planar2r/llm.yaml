# Planar 2R arm, local linear mapping (LLM): 11×11 = 121 SOM units, the study's selection (study.md §7); one epoch per step.
# torchik fit --config configs/planar2r/llm.yaml
trainer:
  accelerator: cpu  # float64 closed-form fits on ~1000 samples; also MPS has no float64
  max_epochs: 50
model:
  model:
    class_path: torchik.models.llm.LLM
    init_args:
      grid: [11, 11]
      schedule:
        epochs: 50
      seed: 0
data:
  robot: planar2r
  seed: 0
  run: 0
