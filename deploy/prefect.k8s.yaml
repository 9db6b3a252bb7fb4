# scenemotion deployments on a Kubernetes work pool: each flow run is a Job running the worker image
# (deploy/Dockerfile), fanning its rooms out on the Dask cluster of deploy/dask/kubernetes.yaml.
# Not exercised on the development machine (no Kubernetes there); see deploy/README.md.
#
#   pip install prefect-kubernetes==0.8.0 prefect-docker==0.7.4        # where you deploy and where the worker runs
#   prefect work-pool create scenemotion-k8s --type kubernetes --base-job-template deploy/k8s-job-template.json
#   export SCENEMOTION_IMAGE=registry.example.com/scenemotion/worker    # read when you deploy
#   prefect --no-prompt deploy --all --prefect-file deploy/prefect.k8s.yaml      # from the repository root
#   prefect worker start --pool scenemotion-k8s        # usually in the cluster: helm chart prefect/prefect-worker
#
# deploy/k8s-job-template.json is the pool's default base job template
# (`prefect work-pool get-default-base-job-template --type kubernetes`) with the shared volume added: a
# ReadWriteMany PersistentVolumeClaim `scenemotion-shared` mounted at /srv/scenemotion, where outputs and
# datasets go. The Dask workers mount the same claim at the same path (deploy/dask/kubernetes.yaml).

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

pull:
  - prefect.deployments.steps.set_working_directory:
      directory: /opt/scenemotion

definitions:
  work_pools:
    k8s: &k8s_pool
      name: scenemotion-k8s
      work_queue_name: default
      job_variables:
        image: "{{ build-image.image }}"
        image_pull_policy: IfNotPresent
        namespace: scenemotion
        finished_job_ttl: 86400
        # the flow-run pod only plans and collects; the rooms run on the Dask workers
        cpu_request: "1"
        memory_request: 2Gi
        env:
          # the Prefect API as pods see it (in-cluster service of the prefect-server helm chart). The server
          # listens beyond loopback, so it runs with PREFECT_SERVER_API_AUTH_STRING (a Secret); the worker's own
          # PREFECT_API_AUTH_STRING (same Secret) is handed to every flow-run pod, so it is not repeated here.
          PREFECT_API_URL: http://prefect-server.prefect.svc.cluster.local:4200/api
          # the scheduler service of deploy/dask/kubernetes.yaml
          SCENEMOTION_DASK_ADDRESS: tcp://scenemotion-dask-scheduler.scenemotion.svc.cluster.local:8786
          # the scene cache every Dask worker reads and writes (credentials: the pods' service account / IRSA)
          SCENEMOTION_CACHE: s3://scenemotion-cache/cache
          PREFECT_HOME: /var/lib/scenemotion/prefect

deployments:
  - name: sample-rooms-k8s
    description: Populate the sample rooms shipped in the image with one person doing sit, lie, stand.
    entrypoint: flows/collection.py:populate_collection
    tags: [scenemotion, collection, kubernetes]
    concurrency_limit: 1
    parameters:
      scenes: [data/scenes]
      scene_root: data/scenes  # scenes outside it are refused (flows/scene_root.py)
      actions: ["sit,lie,stand"]
      samples: 1
      seed: 0
      out: /srv/scenemotion/out/collection
      cache: s3://scenemotion-cache/cache
    work_pool: *k8s_pool
    schedules: []

  - name: nightly-k8s
    description: The scheduled dataset job (see deploy/prefect.yaml) on the cluster. Keep one nightly schedule active.
    entrypoint: flows/dataset.py:generate_dataset
    tags: [scenemotion, dataset, kubernetes]
    concurrency_limit: 1
    parameters:
      root: /srv/scenemotion/datasets
      name: scenemotion
      rooms: 64
      room_seed: 0
      actions: ["sit,lie,stand"]
      samples: 2
      seed: 0
      cache: s3://scenemotion-cache/cache
    work_pool: *k8s_pool
    schedules:
      - cron: "0 2 * * *"
        timezone: UTC
        active: true

  - name: after-retraining-k8s
    description: Repopulate the collection with the checkpoints baked into a new image after `make train`.
    entrypoint: flows/reprocess.py:reprocess_after_retraining
    tags: [scenemotion, reprocess, kubernetes]
    concurrency_limit: 1
    parameters:
      scenes: [data/scenes]
      scene_root: data/scenes  # scenes outside it are refused (flows/scene_root.py)
      checkpoints: data/checkpoints
      actions: ["sit,lie,stand"]
      samples: 1
      seed: 0
      out: /srv/scenemotion/out/collection
      cache: s3://scenemotion-cache/cache
    work_pool: *k8s_pool
    schedules: []
