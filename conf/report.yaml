# Report stage (python -m pipelines.report): executes the jupytext notebook `notebook` with
# nbclient and converts it with nbconvert into one self-contained HTML file `out`.
defaults:
  - override hydra/job_logging: stdout
  - _self_

results: results/paper              # tables of make reproduce
figures: reports/build/figures      # figures stage output
# files of the repository: found from any working directory
notebook: ${stppc_root:}/reports/report_notebook.py  # jupytext percent script kept in git (no outputs)
reconstruction: ${stppc_root:}/reports/reconstruction.md
bench: ${stppc_root:}/results/bench.parquet  # shown when present (make bench)
out: reports/build/report.html
timeout: 600                        # seconds per cell
force: false

hydra:
  run:
    dir: reports/build
  output_subdir: null
  job:
    chdir: false
