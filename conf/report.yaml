# Report stage (python -m pipelines.report): executes the jupytext notebook `notebook` with
# nbclient and converts it with nbconvert into one self-contained HTML file `out`.
defaults:
  - override hydra/job_logging: stdout
  - _self_

results: results/paper              # tables of make reproduce
figures: reports/build/figures      # figures stage output
notebook: reports/report.py         # jupytext percent script kept in git (no outputs)
reconstruction: reports/reconstruction.md
bench: results/bench.parquet        # shown when present
out: reports/build/report.html
timeout: 600                        # seconds per cell
force: false

hydra:
  run:
    dir: reports/build
  output_subdir: null
  job:
    chdir: false
