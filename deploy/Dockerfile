# syntax=docker/dockerfile:1
# The scenemotion worker image: Prefect flow runs (Docker / Kubernetes work pools) and Dask workers
# (deploy/dask/kubernetes.yaml, or `dask worker` anywhere) run from it. It holds the library, the flows,
# the shipped checkpoints, body data and sample rooms, so every worker loads the same models.
#
#   docker build -f deploy/Dockerfile -t scenemotion-worker:0.1.0 .        # from the repository root
#
# Not built on the development machine (it has no Docker); see deploy/README.md.

FROM python:3.11-slim-bookworm

# Debian packages (the same list as scripts/ensure_system_packages.sh, plus what a slim image lacks):
#   libusb-1.0-0 libudev1 libgl1 libegl1 libx11-6   open3d's pybind module links them (it will not import without)
#   libgomp1                                       OpenMP runtime for open3d / numba / scikit-learn
#   sweethome3d-furniture                          real furniture for generate-dataset's procedural rooms
#                                                  (without it rooms fall back to primitives: other rooms, other datasets)
# assimp-testmodels (CMU clips) is only needed to build a training corpus, which this image does not do.
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
      libusb-1.0-0 libudev1 libgl1 libegl1 libx11-6 libgomp1 sweethome3d-furniture \
 && rm -rf /var/lib/apt/lists/*

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1

WORKDIR /opt/scenemotion

# Dependencies first (their layer is rebuilt only when these files change). torch comes from the PyTorch
# CPU index: 2.13.0+cpu satisfies constraints.txt's torch==2.13.0, while PyPI's torch pulls CUDA libraries.
# EXTRA_PIP: the fsspec backend of a shared cache (s3fs for s3://, gcsfs for gs://; empty for none); its
# version must agree with the fsspec pin in constraints.txt.
ARG EXTRA_PIP="s3fs==2026.9.0"
COPY pyproject.toml constraints.txt README.md ./
COPY scenemotion ./scenemotion
COPY tasks ./tasks
COPY flows ./flows
# editable: the library finds data/ (checkpoints, body) next to its source, as in a clone
RUN pip install -c constraints.txt --extra-index-url https://download.pytorch.org/whl/cpu -e '.[orchestration,s3]' ${EXTRA_PIP} \
 && python -c "import torch; assert torch.version.cuda is None, 'a CUDA torch got in: ' + torch.__version__"

# the shipped checkpoints, body model data and sample rooms (about 22 MB), and the deployment files
COPY data ./data
COPY deploy ./deploy

# state (Prefect home, scratch copies of remote scenes) and a default local cache; a collection spread over
# machines gives `cache` an fsspec URI (s3://bucket/scenemotion-cache) instead, and mounts one shared
# filesystem for its outputs at the same path everywhere (see deploy/README.md)
RUN useradd --create-home --uid 1000 scenemotion \
 && mkdir -p /var/lib/scenemotion /var/cache/scenemotion /srv/scenemotion \
 && chown scenemotion /var/lib/scenemotion /var/cache/scenemotion /srv/scenemotion
ENV SCENEMOTION_REPO=/opt/scenemotion \
    SCENEMOTION_STATE=/var/lib/scenemotion \
    SCENEMOTION_CACHE=/var/cache/scenemotion \
    PREFECT_HOME=/var/lib/scenemotion/prefect \
    NUMBA_CACHE_DIR=/var/lib/scenemotion/numba \
    PREFECT_SERVER_ANALYTICS_ENABLED=false
USER scenemotion

# fail the build, not the first flow run, when a system library or a checkpoint is missing
RUN python -c "import open3d, igl, flows.room, prefect_dask; \
from scenemotion.io.checkpoints import resolve_checkpoint_dir; \
assert (resolve_checkpoint_dir('data/checkpoints') / 'completion.pt').is_file()" \
 && scenemotion --help > /dev/null

CMD ["python", "-m", "prefect", "version"]
