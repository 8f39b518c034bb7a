# Kubernetes Indexed Job: one pod per shard of a disperse sweep, all writing into one
# ReadWriteMany volume. Set `completions` and `parallelism` to the shard count N and the same N
# in --shard below. A pod that fails or is evicted is retried by the Job controller and
# resumes its shard (`--resume`) from the last complete batch. The volume's directory is the
# dataset; there is nothing to merge.
#
#   kubectl create configmap disperse-spec --from-file=spec.toml=examples/sweeps/entry-lhs.toml
#   kubectl apply -f deploy/k8s-sweep.yaml
apiVersion: batch/v1
kind: Job
metadata:
  name: disperse-sweep
spec:
  completionMode: Indexed
  completions: 16
  parallelism: 16
  backoffLimitPerIndex: 3
  maxFailedIndexes: 0
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: disperse
          image: registry.example.com/disperse:0.1.0   # an image with the disperse binary
          command: ["/bin/sh", "-c"]
          args:
            - exec disperse sweep /spec/spec.toml --out /results/entry
              --shard "${JOB_COMPLETION_INDEX}/16" --threads 4 --resume
          resources:
            requests: { cpu: "4", memory: 2Gi }
            limits: { cpu: "4", memory: 4Gi }
          volumeMounts:
            - { name: spec, mountPath: /spec, readOnly: true }
            - { name: results, mountPath: /results }
      volumes:
        - name: spec
          configMap: { name: disperse-spec }
        - name: results
          persistentVolumeClaim: { claimName: disperse-results }   # ReadWriteMany
