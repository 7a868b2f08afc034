# adfq-train on Kubernetes with KubeRay (RayCluster, ray.io/v1; needs the KubeRay operator).
#
# The head pod runs `adfq-train launch --backend ray` and with it the run's Zenoh router; the
# `learner-gpu` group holds the run folder (`adfq_storage`: replay, learner, evaluator, the
# learner on its GPU); the `actors` group offers `adfq_actor` slots. Ray only places the
# processes: every transition and weight goes over Zenoh with mutual TLS and passwords, the
# certificates made on the shared volume for the head pod's address.
#
# Ray's control plane is not a trust boundary: keep this cluster's pods on a private network
# (a NetworkPolicy that admits only each other), and keep `--secrets` on.
#
# The image is deploy/Dockerfile built with Ray: docker build --build-arg EXTRAS='[ray]' .
# kubectl apply -f deploy/kuberay/raycluster.yaml; the run's state: kubectl logs adfq-head-...
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: adfq-runs
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 50Gi
---
apiVersion: ray.io/v1
kind: RayCluster
metadata:
  name: adfq
  annotations:
    # Our own container commands: the head runs the launch after `ray start`.
    ray.io/overwrite-container-cmd: "true"
spec:
  rayVersion: "2.60.0"
  headGroupSpec:
    rayStartParams:
      num-cpus: "0"
      include-dashboard: "false"
    template:
      spec:
        containers:
          - name: ray-head
            image: adfq-train:ray
            command: ["/bin/bash", "-c", "--"]
            args:
              - |
                set -euo pipefail
                ulimit -n 65536
                $KUBERAY_GEN_RAY_START_CMD &
                until python -c "import ray, sys; ray.init(address='auto', log_to_driver=False); sys.exit(0 if ray.cluster_resources().get('adfq_actor', 0) >= $ACTORS and ray.cluster_resources().get('adfq_storage', 0) >= 1 else 1)" 2>/dev/null; do sleep 5; done
                secrets="/runs/$RUN_NAME-secrets"
                [ -f "$secrets/ca.pem" ] || adfq-train certs make --out "$secrets" --actors "$ACTORS" --router-host "$POD_IP"
                resume=""
                [ -f "/runs/$RUN_NAME/config.toml" ] && resume="--resume"
                adfq-train launch --backend ray --address auto --actors "$ACTORS" --preset "$PRESET" --steps "$STEPS" --set learner.device=cuda --run-dir "/runs/$RUN_NAME" --secrets "$secrets" $resume || echo "launch exited with $?"
                wait
            env:
              - name: POD_IP
                valueFrom:
                  fieldRef:
                    fieldPath: status.podIP
              - name: RAY_USAGE_STATS_ENABLED
                value: "0"
              - name: RUN_NAME
                value: attn-k8s
              - name: PRESET
                value: attn
              - name: STEPS
                value: "30000"
              - name: ACTORS
                value: "8"
            ports:
              - containerPort: 6379
                name: gcs-server
            resources:
              requests: {cpu: "2", memory: 4Gi}
              limits: {cpu: "2", memory: 4Gi}
            volumeMounts:
              - {name: runs, mountPath: /runs}
        volumes:
          - name: runs
            persistentVolumeClaim:
              claimName: adfq-runs
  workerGroupSpecs:
    - groupName: actors
      replicas: 2
      minReplicas: 2
      maxReplicas: 2
      resources:
        adfq_actor: "4"
      rayStartParams: {}
      template:
        spec:
          containers:
            - name: ray-worker
              image: adfq-train:ray
              command: ["/bin/bash", "-c", "--"]
              args: ["ulimit -n 65536; exec $KUBERAY_GEN_RAY_START_CMD"]
              env:
                - name: RAY_USAGE_STATS_ENABLED
                  value: "0"
              resources:
                requests: {cpu: "4", memory: 8Gi}
                limits: {cpu: "4", memory: 8Gi}
              volumeMounts:
                - {name: runs, mountPath: /runs}
          volumes:
            - name: runs
              persistentVolumeClaim:
                claimName: adfq-runs
    - groupName: learner-gpu
      replicas: 1
      minReplicas: 1
      maxReplicas: 1
      resources:
        adfq_storage: "1"
      rayStartParams: {}
      template:
        spec:
          containers:
            - name: ray-worker
              image: adfq-train:ray
              command: ["/bin/bash", "-c", "--"]
              args: ["ulimit -n 65536; exec $KUBERAY_GEN_RAY_START_CMD"]
              env:
                - name: RAY_USAGE_STATS_ENABLED
                  value: "0"
              resources:
                requests: {cpu: "4", memory: 16Gi, nvidia.com/gpu: "1"}
                limits: {cpu: "4", memory: 16Gi, nvidia.com/gpu: "1"}
              volumeMounts:
                - {name: runs, mountPath: /runs}
          volumes:
            - name: runs
              persistentVolumeClaim:
                claimName: adfq-runs
