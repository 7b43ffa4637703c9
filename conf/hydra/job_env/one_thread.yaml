# @package hydra.job.env_set
# One BLAS and one numba thread per job (the jobs are the parallelism), and one numba compile
# cache shared by all jobs, so they load the compiled kernel instead of each compiling it.
# Used by the parallel launchers in conf/hydra/launcher/; pipelines.common.SweepTracking
# exports it before the launcher starts its workers, Hydra sets it again inside each job.
OMP_NUM_THREADS: "1"
OPENBLAS_NUM_THREADS: "1"
MKL_NUM_THREADS: "1"
NUMBA_NUM_THREADS: "1"
NUMBA_CACHE_DIR: ${oc.env:NUMBA_CACHE_DIR,${stppc_root:}/.numba_cache}
