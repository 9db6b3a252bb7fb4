# scenemotion deployments on a process work pool of this machine (see deploy/README.md).
#
#   prefect work-pool create scenemotion-local --type process
#   prefect --no-prompt deploy --all --prefect-file deploy/prefect.yaml      # from the repository root
#   SCENEMOTION_REPO=/path/to/clone prefect worker start --pool scenemotion-local   # from anywhere
#   prefect deployment run populate-collection/sample-rooms
#
# Entrypoints are relative to the repository root, so `prefect deploy` runs there. A worker starts each
# flow run in a fresh temporary folder; the pull step below moves it into the repository named by the
# worker's $SCENEMOTION_REPO, read when the run starts (a clone anywhere works; export the variable in
# the shell that deploys only if you want that path baked into the deployments). Relative parameters
# (data/scenes, out, datasets) are then relative to the repository.
#
# The Dask cluster of every run comes from the worker's environment (flows.runtime.dask_runner):
# $SCENEMOTION_DASK_ADDRESS (an existing scheduler, deploy/dask/) or $SCENEMOTION_DASK_WORKERS (a
# LocalCluster of that many processes, default 2). The scene cache is the `cache` parameter, else the
# worker's $SCENEMOTION_CACHE, else ~/.cache/scenemotion. Docker and Kubernetes variants of this
# file: deploy/prefect.docker.yaml, deploy/prefect.k8s.yaml.
#
# Scene parameters are accepted only under the scene root: the worker's $SCENEMOTION_SCENE_ROOT, narrowed by
# each deployment's `scene_root` parameter (flows/scene_root.py). A server reachable beyond this machine
# runs with PREFECT_SERVER_API_AUTH_STRING and every worker with PREFECT_API_AUTH_STRING (deploy/README.md).

name: scenemotion
prefect-version: 3.9.1

build: null
push: null

pull:
  - prefect.deployments.steps.set_working_directory:
      directory: "{{ $SCENEMOTION_REPO }}"

definitions:
  work_pools:
    local: &local_pool
      name: scenemotion-local
      work_queue_name: default
      job_variables: {}

deployments:
  - name: sample-rooms
    description: Populate the shipped sample rooms (data/scenes) with one person doing sit, lie, stand.
    entrypoint: flows/collection.py:populate_collection
    tags: [scenemotion, collection]
    concurrency_limit: 1
    parameters:
      scenes: [data/scenes]
      scene_root: data/scenes  # scenes outside it are refused (flows/scene_root.py)
      actions: ["sit,lie,stand"]
      samples: 1
      seed: 0
      out: out/collection
    work_pool: *local_pool
    schedules: []

  - name: nightly
    description: >-
      The scheduled job: make 4 procedural rooms, populate them with 2 people each and write a versioned
      parquet dataset under datasets/scenemotion/<version>/ (unchanged inputs: every stage cached, same version).
    entrypoint: flows/dataset.py:generate_dataset
    tags: [scenemotion, dataset]
    concurrency_limit: 1
    parameters:
      root: datasets
      name: scenemotion
      rooms: 4
      room_seed: 0
      actions: ["sit,lie,stand"]
      samples: 2
      seed: 0
    work_pool: *local_pool
    schedules:
      - cron: "0 2 * * *"
        timezone: UTC
        active: true

  - name: after-retraining
    description: >-
      Repopulate the sample-rooms collection with the checkpoints in data/checkpoints after `make train`;
      stages that do not read a changed model are cache hits (out/collection/reprocess.json says which).
    entrypoint: flows/reprocess.py:reprocess_after_retraining
    tags: [scenemotion, reprocess]
    concurrency_limit: 1
    parameters:
      scenes: [data/scenes]
      scene_root: data/scenes  # scenes outside it are refused (flows/scene_root.py)
      checkpoints: data/checkpoints
      actions: ["sit,lie,stand"]
      samples: 1
      seed: 0
      out: out/collection
    work_pool: *local_pool
    schedules: []
