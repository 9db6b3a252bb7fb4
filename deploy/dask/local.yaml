# The Dask cluster every flow run starts by default: distributed.LocalCluster with these keyword arguments
# (flows.runtime.dask_runner builds them; tests/test_deploy.py checks that they agree).
#   n_workers  --workers N of `scenemotion collection`, or $SCENEMOTION_DASK_WORKERS of a deployment's worker
#   env        worker processes get these plus every PREFECT_* and SCENEMOTION_* variable of the flow run
#
# One worker process per core, one thread each: one room at a time per process, and no BLAS/OpenMP
# threads competing for the cores. A flow run stops its LocalCluster when it ends; for one cluster that
# many runs share, start the same thing by hand and pass its address (deploy/README.md):
#   dask scheduler --host 127.0.0.1 --port 8786
#   OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 PREFECT_API_URL=... \
#     dask worker tcp://127.0.0.1:8786 --nworkers 2 --nthreads 1 --memory-limit 4GiB --preload flows.worker
n_workers: 2
threads_per_worker: 1
processes: true
memory_limit: 4GiB
preload: [flows.worker]        # import the library and the stage tasks while the cluster starts
dashboard_address: null      # no dashboard port to collide with a second run on the same machine
env:
  OMP_NUM_THREADS: "1"
  MKL_NUM_THREADS: "1"
  OPENBLAS_NUM_THREADS: "1"
