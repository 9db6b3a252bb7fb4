# A Dask cluster on Kubernetes for the deployments of deploy/prefect.k8s.yaml, as a DaskCluster custom
# resource of the Dask Kubernetes operator (dask-kubernetes 2026.3.0). Not exercised on the development
# machine (no Kubernetes there).
#
#   helm install --repo https://helm.dask.org --create-namespace -n dask-operator --generate-name dask-kubernetes-operator
#   kubectl create namespace scenemotion
#   kubectl apply -n scenemotion -f deploy/dask/kubernetes.yaml      # after setting `image` below (twice)
#   kubectl scale -n scenemotion daskcluster scenemotion-dask --replicas 16
#
# The operator creates the scheduler Service `scenemotion-dask-scheduler`; flow runs reach it at
#   tcp://scenemotion-dask-scheduler.scenemotion.svc.cluster.local:8786
# (SCENEMOTION_DASK_ADDRESS in deploy/prefect.k8s.yaml). From a laptop:
#   kubectl port-forward -n scenemotion svc/scenemotion-dask-scheduler 8786:8786
#   scenemotion collection rooms/ --dask-address tcp://localhost:8786 --cache s3://scenemotion-cache/cache ...
# (then the workers must reach the Prefect server and the rooms' paths too: a cluster-side run is simpler.)
#
# Every worker runs the worker image (deploy/Dockerfile: library, flows, checkpoints, body data), one process of
# one thread per pod (one room at a time, as in deploy/dask/local.yaml), preloading the library. Workers read and
# write the scene cache at SCENEMOTION_CACHE (s3fs is in the image; credentials from the pod's service account)
# and write outputs under /srv/scenemotion, the ReadWriteMany claim the flow-run pods mount at the same path.
apiVersion: kubernetes.dask.org/v1
kind: DaskCluster
metadata:
  name: scenemotion-dask
  namespace: scenemotion
spec:
  worker:
    replicas: 4
    spec:
      securityContext:
        fsGroup: 1000
      containers:
        - name: worker
          image: registry.example.com/scenemotion/worker:0.1.0
          imagePullPolicy: IfNotPresent
          args:
            - dask
            - worker
            - --name
            - $(DASK_WORKER_NAME)
            - --nthreads
            - "1"
            - --memory-limit
            - 4GiB
            - --preload
            - flows.worker
            - --dashboard
            - --dashboard-address
            - "8788"
          # The Prefect server has a login (deploy/README.md, "A server beyond this machine"): add, from the
          # Secret that holds it,
          #   - name: PREFECT_API_AUTH_STRING
          #     valueFrom: {secretKeyRef: {name: prefect-auth, key: auth-string}}
          # The scheduler is a ClusterIP service (plain tcp:// inside the cluster); exposed beyond it, run
          # scheduler and workers with --protocol tls --tls-ca-file/--tls-cert/--tls-key (mounted Secrets).
          env:
            - name: PREFECT_API_URL
              value: http://prefect-server.prefect.svc.cluster.local:4200/api
            - name: SCENEMOTION_CACHE
              value: s3://scenemotion-cache/cache
            - name: OMP_NUM_THREADS
              value: "1"
            - name: MKL_NUM_THREADS
              value: "1"
            - name: OPENBLAS_NUM_THREADS
              value: "1"
          resources:
            requests: {cpu: "1", memory: 4Gi}
            limits: {cpu: "1", memory: 5Gi}
          ports:
            - name: http-dashboard
              containerPort: 8788
              protocol: TCP
          volumeMounts:
            - name: shared
              mountPath: /srv/scenemotion
      volumes:
        - name: shared
          persistentVolumeClaim:
            claimName: scenemotion-shared
  scheduler:
    spec:
      containers:
        - name: scheduler
          image: registry.example.com/scenemotion/worker:0.1.0
          imagePullPolicy: IfNotPresent
          args:
            - dask
            - scheduler
            - --host
            - 0.0.0.0
          ports:
            - name: tcp-comm
              containerPort: 8786
              protocol: TCP
            - name: http-dashboard
              containerPort: 8787
              protocol: TCP
          readinessProbe:
            httpGet: {port: http-dashboard, path: /health}
            initialDelaySeconds: 5
            periodSeconds: 10
          livenessProbe:
            httpGet: {port: http-dashboard, path: /health}
            initialDelaySeconds: 15
            periodSeconds: 20
          resources:
            requests: {cpu: "1", memory: 2Gi}
    service:
      type: ClusterIP
      selector:
        dask.org/cluster-name: scenemotion-dask
        dask.org/component: scheduler
      ports:
        - name: tcp-comm
          protocol: TCP
          port: 8786
          targetPort: tcp-comm
        - name: http-dashboard
          protocol: TCP
          port: 8787
          targetPort: http-dashboard
