# Tradeoff stage (python -m pipelines.tradeoff): STPPC's auxiliary-system rates b_{j,l}, b_{j,u}
# of eq. (9), tied over the orders j, swept on a grid; every tuning runs at the robustness
# stage's design points (its `robustness` node: parameters, samples, seed; the same sampling
# function, so `sample` joins with robustness_design_points.parquet) and at the paper scenario
# (the default point). `make tradeoff` runs this full sweep; `make reproduce` a reduced one
# (stppc.stages.provenance.REDUCED_TRADEOFF).
# The scenario groups are those of robustness.yaml (their values: the default point).
defaults:
  - tradeoff_schema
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
  - unknowns@robustness.parameters: robustness   # the unknowns: conf/unknowns/robustness.yaml
  - sobol: robustness   # the robustness stage's design points: conf/sobol/robustness.yaml
  - override hydra/job_logging: stdout
  - _self_

tradeoff:
  # The rate of the lower and of the upper bound's chain (1/s), each applied to every order j:
  # the 1-2-5 series over 0.1-20 (log-spaced, 8 values, the paper's 0.5 among them). The grid is
  # b_l x b_u (64 tunings); the config's own controller.b_l, controller.b_u (the paper's 0.5) is
  # added when it is not on the grid, and flagged paper.
  b_l: [0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0]
  b_u: [0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0]
  batch_runs: 256       # closed-loop runs per kernel call (the sampled trajectories of one call in memory)

# The points: the `robustness` node of conf/sobol/robustness.yaml as it is (512 Sobol points, the
# full robustness design of make robustness; make reproduce: robustness.samples=64, the reduced
# one). The first 2^m points of a scrambled Sobol sequence do not depend on how many are drawn, so
# `sample` joins with both robustness runs.

out_dir: ${hydra:runtime.output_dir}
force: false

hydra:
  run:
    dir: outputs/${hydra:job.name}/${now:%Y-%m-%d_%H-%M-%S.%f}
  output_subdir: null
  job:
    chdir: false
