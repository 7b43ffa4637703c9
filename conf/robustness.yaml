# Robustness stage (python -m pipelines.robustness): which claims of the paper hold across
# plausible values of what the paper leaves out (the assumptions register A1..A15 of
# reports/reconstruction.md). The scenario groups are those of config.yaml / compare.yaml; their
# values are the default point of the design. `robustness.samples=64` is the reduced size
# that `make reproduce` uses.
defaults:
  - robustness_schema
  - plant: pendulum
  - topology: paper
  - leader: paper
  - disturbance: paper
  - saturation: paper
  - controller: stppc
  - controller@baseline: ptftc
  - solver: rk4
  - scenario: paper
  - unknowns@robustness.parameters: robustness
  - observer: null
  - aux: null
  - shift: null
  - sobol: robustness   # the robustness node: conf/sobol/robustness.yaml
  - override hydra/job_logging: stdout
  - _self_

# Claim thresholds, as in compare.yaml (stppc.analysis.claims.Thresholds).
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
