"""A Dask cluster of Slurm jobs (dask-jobqueue) for `scenemotion collection --dask-address` and deployments.

Run it on a login node whose compute nodes see the same clone and virtual environment (a shared home or
project filesystem), and keep it running while collections use it: the scheduler lives in this process.

    pip install dask-jobqueue==0.9.0
    export PREFECT_API_URL=http://login1:4200/api       # a server the compute nodes reach
    python deploy/dask/slurm.py --jobs 4 --cores 16 --memory 64GiB --walltime 08:00:00 --account myproj
    # prints  SCENEMOTION_DASK_ADDRESS=tcp://10.1.2.3:8786
    scenemotion collection rooms/ --actions sit,lie,stand --dask-address tcp://10.1.2.3:8786 \
        --cache s3://bucket/scenemotion-cache --out /shared/scenemotion/out

Each job runs `--cores` worker processes of one thread (one room at a time each) that preload the library.
Outputs are written by the workers, so `--out` must be on the shared filesystem; the cache is that
filesystem or an fsspec URI. `--dry-run` prints the batch script of one job and submits nothing.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command-line options: how many jobs of what size, and what the workers need to reach."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--jobs", type=int, default=2, help="Slurm jobs to submit (default 2)")
    p.add_argument("--cores", type=int, default=8, help="cores per job = worker processes per job (default 8)")
    p.add_argument("--memory", default="32GiB", help="memory per job, shared by its workers (default 32GiB)")
    p.add_argument("--walltime", default="04:00:00", help="walltime per job (default 04:00:00)")
    p.add_argument("--queue", help="partition (#SBATCH -p)")
    p.add_argument("--account", help="account (#SBATCH -A)")
    p.add_argument("--interface", help="network interface the workers and the scheduler talk on, e.g. ib0")
    p.add_argument("--port", type=int, default=8786, help="scheduler port (default 8786)")
    p.add_argument("--repo", default=str(REPO), help="the clone on the shared filesystem (default: this one)")
    p.add_argument("--python", default=sys.executable, help="python of the virtual environment (default: this one)")
    p.add_argument("--api-url", default=os.environ.get("PREFECT_API_URL"),
                   help="Prefect API the workers report task states to (default $PREFECT_API_URL)")
    p.add_argument("--cache", default=os.environ.get("SCENEMOTION_CACHE"),
                   help="default scene cache of the workers (folder on the shared filesystem or fsspec URI)")
    p.add_argument("--dry-run", action="store_true", help="print one job's batch script and exit")
    args = p.parse_args(argv)
    if args.jobs < 1 or args.cores < 1:
        p.error(f"--jobs {args.jobs} --cores {args.cores}: give at least one job of at least one core")
    if not args.api_url and not args.dry_run:
        p.error("no Prefect API: give --api-url or set PREFECT_API_URL to a server the compute nodes reach "
                "(the Dask workers report every task's state there)")
    return args


def prologue(args: argparse.Namespace) -> list[str]:
    """Shell lines each job runs before its workers start: the clone, one thread per process, the API."""
    lines = [f"cd {shlex.quote(args.repo)}",
             "export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1",
             "export PREFECT_SERVER_ANALYTICS_ENABLED=false",
             # node-local state: Prefect home and scratch copies of remote scenes
             'export SCENEMOTION_STATE="${TMPDIR:-/tmp}/scenemotion-${SLURM_JOB_ID:-0}"']
    if args.api_url:
        lines.append(f"export PREFECT_API_URL={shlex.quote(args.api_url)}")
    if args.cache:
        lines.append(f"export SCENEMOTION_CACHE={shlex.quote(args.cache)}")
    return lines


def make_cluster(args: argparse.Namespace):
    """The SLURMCluster (its scheduler starts in this process; no job is submitted yet)."""
    try:
        from dask_jobqueue import SLURMCluster
    except ImportError:
        sys.exit("dask-jobqueue is not installed: pip install dask-jobqueue==0.9.0")
    return SLURMCluster(cores=args.cores, processes=args.cores, memory=args.memory, walltime=args.walltime,
                        queue=args.queue, account=args.account, interface=args.interface,
                        job_name="scenemotion-dask", python=args.python,
                        # a dry run binds no fixed port (a running cluster may hold it)
                        scheduler_options={"port": 0 if args.dry_run else args.port,
                                           "dashboard_address": ":0" if args.dry_run else ":8787"},
                        job_script_prologue=prologue(args),
                        worker_extra_args=["--preload", "flows.worker"],
                        log_directory=str(Path(args.repo) / ".scenemotion" / "slurm-logs"))


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    cluster = make_cluster(args)
    try:
        if args.dry_run:
            print(cluster.job_script())
            return
        cluster.scale(jobs=args.jobs)
        print(f"SCENEMOTION_DASK_ADDRESS={cluster.scheduler_address}", flush=True)
        print(f"dashboard: {cluster.dashboard_link}; {args.jobs} job(s) of {args.cores} workers submitted; "
              "Ctrl-C stops the cluster", flush=True)
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        cluster.close()


if __name__ == "__main__":
    main()
