# Figures stage (python -m pipelines.figures): reads the parquet tables under `results`
# (never simulates) and writes fig1..fig8 (and extras) as PNG and PDF into `out_dir`.
defaults:
  - override hydra/job_logging: stdout
  - _self_

results: results/paper          # simulate/, compare/, ablate/ of make reproduce
out_dir: reports/build/figures
dpi: 200                        # PNG resolution (150 to 1200)
formats: [png, pdf]
force: false

hydra:
  run:
    dir: ${out_dir}
  output_subdir: null
  job:
    chdir: false
