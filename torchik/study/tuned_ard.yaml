# The six local models' tuned settings with a per-dimension input metric (ARD weights), per robot, as selected on
# validation data only by scripts/bench_local_vs_mlp.py (2026-12-22; the table is in benchmarks/README.md,
# "Local models against the MLP"). Each entry is the model
#     InputMetric(<class>(**settings, seed=s), scale, standardize=standardize)      # torchik.models.metric
# (``grid`` a tuple, ``schedule`` a torchik.quantizers.SOMSchedule). ``scale: null`` with ``kept_tuned: true``: the
# weighted model did not beat the tuned one on validation, and the entry is the tuned model itself (raw inputs;
# LWR: standardized inputs, whose ``bandwidth`` is the factor on each coordinate's standard deviation).
# Replay without the selection: python scripts/bench_local_vs_mlp.py --from-config configs/tuned_ard.yaml
# These are not the study's protocol settings, which they do not change: `torchik study` fits each entry once on
# run 0's split, beside the baselines (report.md, "Local models with a per-dimension input metric"; --no-ard: not).
planar2r:
  RBFN:
    settings: {n_centers: 640, normalized: false, trend: 2, width_factor: 2.0, ridge: 1.0e-10}
    scale: null
    standardize: false
    kept_tuned: true
  LMN:
    settings: {n_centers: 400, fitting: global, width_factor: 2.0, ridge: 1.0e-09}
    scale: [1.0, 1.0]
    standardize: true
    kept_tuned: false
  LWR:
    settings: {bandwidth: 0.0625, degree: 2, cutoff: 0.0}
    scale: null
    standardize: true
    kept_tuned: true
  LLM:
    settings:
      grid: [8, 8]
      degree: 2
    scale: null
    standardize: false
    kept_tuned: true
  KSOM:
    settings:
      grid: [25, 25]
      k: 12
      degree: 2
      schedule: {epochs: 50, mode: batch, sigma_f: 0.2}
    scale: null
    standardize: false
    kept_tuned: true
  CP:
    settings:
      grid: [28, 28]
      schedule: {epochs: 100}
    scale: null
    standardize: false
    kept_tuned: true
puma560:
  RBFN:
    settings: {n_centers: 320, normalized: false, trend: 4, width_factor: 4.0, ridge: 1.0e-10}
    scale: [1.0, 0.5, 1.0]
    standardize: true
    kept_tuned: false
  LMN:
    settings: {n_centers: 100, fitting: global, width_factor: 3.0, ridge: 1.0e-12}
    scale: [2.0, 1.0, 2.0]
    standardize: true
    kept_tuned: false
  LWR:
    settings: {bandwidth: 0.25, degree: 2, cutoff: 0.0001}
    scale: null
    standardize: true
    kept_tuned: true
  LLM:
    settings:
      grid: [4, 4]
      degree: 2
    scale: null
    standardize: false
    kept_tuned: true
  KSOM:
    settings:
      grid: [25, 25]
      k: 20
      degree: 2
      schedule: {epochs: 50, mode: batch, sigma_f: 0.2}
    scale: [2.0, 1.0, 2.0]
    standardize: true
    kept_tuned: false
  CP:
    settings:
      grid: [20, 20]
      schedule: {epochs: 50}
    scale: null
    standardize: false
    kept_tuned: true
hp6:
  RBFN:
    settings: {n_centers: 640, normalized: false, trend: 4, width_factor: 4.0, ridge: 1.0e-10}
    scale: [2.0, 1.0, 1.0]
    standardize: true
    kept_tuned: false
  LMN:
    settings: {n_centers: 200, fitting: global, width_factor: 4.0, ridge: 1.0e-12}
    scale: [2.0, 1.0, 2.0]
    standardize: true
    kept_tuned: false
  LWR:
    settings: {bandwidth: 0.25, degree: 2, cutoff: 0.0001}
    scale: [2.0, 0.5, 2.0]
    standardize: true
    kept_tuned: false
  LLM:
    settings:
      grid: [5, 5]
      degree: 2
    scale: [1.0, 0.5, 1.0]
    standardize: true
    kept_tuned: false
  KSOM:
    settings:
      grid: [25, 25]
      k: 20
      degree: 2
      schedule: {epochs: 50, mode: batch, sigma_f: 0.2}
    scale: [2.0, 0.5, 1.0]
    standardize: true
    kept_tuned: false
  CP:
    settings:
      grid: [24, 24]
      schedule: {epochs: 50}
    scale: null
    standardize: false
    kept_tuned: true
