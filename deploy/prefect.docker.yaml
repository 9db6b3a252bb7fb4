# scenemotion deployments on a Docker work pool: each flow run is a container of the worker image
# (deploy/Dockerfile). Not exercised on the development machine (no Docker there); see deploy/README.md.
#
#   pip install prefect-docker==0.7.4                                   # where you deploy and where the worker runs
#   prefect work-pool create scenemotion-docker --type docker
#   export SCENEMOTION_IMAGE=registry.example.com/scenemotion/worker    # read when you deploy
#   prefect --no-prompt deploy --all --prefect-file deploy/prefect.docker.yaml   # from the repository root
#   prefect worker start --pool scenemotion-docker
#
# `prefect deploy` builds the image from the repository root with deploy/Dockerfile (BuildKit, which reads
# deploy/Dockerfile.dockerignore so .venv/, corpus/ and caches stay out of the context), tags it with the
# build time and pushes it; each deployment runs the image it was deployed with. Drop the push step for a
# worker on the machine that built the image.
#
# The worker hands its own PREFECT_API_URL to the container (127.0.0.1/localhost becomes
# host.docker.internal, mapped to the host on Linux): start the server with `prefect server start --host
# 0.0.0.0` so a container reaches it. Outputs and datasets go to /srv/scenemotion, bind-mounted at the same
# path in every container and on every Dask worker; the scene cache is shared there too, or is an fsspec URI.

name: scenemotion
prefect-version: 3.9.1

build:
  - prefect_docker.deployments.steps.build_docker_image:
      id: build-image
      requires: prefect-docker>=0.7.4
      image_name: "{{ $SCENEMOTION_IMAGE }}"
      dockerfile: deploy/Dockerfile
      build_backend: buildx

push:
  - prefect_docker.deployments.steps.push_docker_image:
      requires: prefect-docker>=0.7.4
      image_name: "{{ build-image.image_name }}"
      tag: "{{ build-image.tag }}"

# the image holds the repository at /opt/scenemotion (its WORKDIR); entrypoints and data/ are relative to it
pull:
  - prefect.deployments.steps.set_working_directory:
      directory: /opt/scenemotion

definitions:
  work_pools:
    docker: &docker_pool
      name: scenemotion-docker
      work_queue_name: default
      job_variables:
        image: "{{ build-image.image }}"
        image_pull_policy: IfNotPresent
        auto_remove: true
        mem_limit: 16g
        volumes:
          - /srv/scenemotion:/srv/scenemotion
        env:
          # a LocalCluster of this many processes inside the flow-run container ...
          SCENEMOTION_DASK_WORKERS: "2"
          # ... or an existing Dask cluster (deploy/dask/), whose workers run the same image:
          # SCENEMOTION_DASK_ADDRESS: tcp://dask-scheduler.example.com:8786
          SCENEMOTION_CACHE: /srv/scenemotion/cache          # or s3://bucket/scenemotion-cache (s3fs is in the image)
          PREFECT_HOME: /var/lib/scenemotion/prefect         # not the worker's own PREFECT_HOME, which it passes on
          # PREFECT_API_URL: http://prefect.example.com:4200/api   # only when the worker's own URL is not reachable

deployments:
  - name: sample-rooms-docker
    description: Populate the sample rooms shipped in the image with one person doing sit, lie, stand.
    entrypoint: flows/collection.py:populate_collection
    tags: [scenemotion, collection, docker]
    concurrency_limit: 1
    parameters:
      scenes: [data/scenes]
      scene_root: data/scenes  # scenes outside it are refused (flows/scene_root.py)
      actions: ["sit,lie,stand"]
      samples: 1
      seed: 0
      out: /srv/scenemotion/out/collection
    work_pool: *docker_pool
    schedules: []

  - name: nightly-docker
    description: The scheduled dataset job (see deploy/prefect.yaml), in containers. Keep one nightly schedule active.
    entrypoint: flows/dataset.py:generate_dataset
    tags: [scenemotion, dataset, docker]
    concurrency_limit: 1
    parameters:
      root: /srv/scenemotion/datasets
      name: scenemotion
      rooms: 4
      room_seed: 0
      actions: ["sit,lie,stand"]
      samples: 2
      seed: 0
    work_pool: *docker_pool
    schedules:
      - cron: "0 2 * * *"
        timezone: UTC
        active: true

  - name: after-retraining-docker
    description: >-
      Repopulate the collection with the checkpoints baked into the image (a new image after `make train`).
    entrypoint: flows/reprocess.py:reprocess_after_retraining
    tags: [scenemotion, reprocess, docker]
    concurrency_limit: 1
    parameters:
      scenes: [data/scenes]
      scene_root: data/scenes  # scenes outside it are refused (flows/scene_root.py)
      checkpoints: data/checkpoints
      actions: ["sit,lie,stand"]
      samples: 1
      seed: 0
      out: /srv/scenemotion/out/collection
    work_pool: *docker_pool
    schedules: []
