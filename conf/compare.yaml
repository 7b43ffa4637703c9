# Compare stage (python -m pipelines.compare): STPPC (`controller`) and the baseline stand-in
# for ref. [30] (`baseline`, the ptftc option of the controller group) on the same scenario.
# The groups are those of config.yaml; `baseline.<key>=...` overrides the baseline only.
defaults:
  - compare_schema
  - plant: pendulum
  - topology: paper
  - leader: paper
  - disturbance: paper
  - saturation: paper
  - controller: stppc
  - controller@baseline: ptftc
  - solver: rk4
  - scenario: paper
  - observer: null
  - aux: null
  - shift: null
  - override hydra/job_logging: stdout
  - _self_

# Also simulate the alternative readings and diagnostics of stppc.analysis.comparison.VARIANTS (the
# claim ledger needs them to tell "reproduced" from "reproduced under assumption").
variants: true
# Claim thresholds (stppc.analysis.claims.Thresholds; the module docstring says why each value).
claims:
  time_tolerance_s: 1.0
  saturation_times: [7.0, 12.0]
  max_observer_nrmse: 0.1
  max_growth: 2.0
  event_samples: 2

out_dir: ${hydra:runtime.output_dir}
force: false

hydra:
  run:
    dir: outputs/${hydra:job.name}/${now:%Y-%m-%d_%H-%M-%S.%f}
  output_subdir: null
  job:
    chdir: false
