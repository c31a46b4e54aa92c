# The learner: a Job. It exits 0 once its budget (FUSION_LEARNER__TOTAL_UPDATES) is trained and
# the Job is complete: it stays down, the policy and summary.json in learner-checkpoints. A crash
# (a non-zero exit) restarts it in place (OnFailure) and it resumes from its newest checkpoint.
apiVersion: batch/v1
kind: Job
metadata:
  name: learner
  labels:
    app.kubernetes.io/part-of: fusionrl
    app.kubernetes.io/component: learner
spec:
  completions: 1
  parallelism: 1
  # restarts before Kubernetes gives up on the Job (compose and Swarm restart without limit)
  backoffLimit: 20
  template:
    metadata:
      labels:
        app.kubernetes.io/part-of: fusionrl
        app.kubernetes.io/component: learner
    spec:
      restartPolicy: OnFailure
      shareProcessNamespace: true
      enableServiceLinks: false
      automountServiceAccountToken: false
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: learner
          image: fusionrl:cpu
          imagePullPolicy: IfNotPresent
          args: ["learner"]
          envFrom:
            - configMapRef:
                name: fusionrl-settings
          env:
            - name: FUSION_ZENOH__USER
              value: learner
            - name: FUSION_ZENOH__PASSWORD
              valueFrom:
                secretKeyRef: {name: fusionrl-passwords, key: FUSIONRL_LEARNER_PASSWORD}
            - name: FUSION_LEARNER__CHECKPOINT_DIR
              value: /data/checkpoints
            - name: FUSION_LEARNER__TENSORBOARD_DIR
              value: /data/tensorboard
          readinessProbe:
            exec:
              command: ["fusion-entrypoint", "healthcheck", "learner"]
            initialDelaySeconds: 60
            periodSeconds: 10
            timeoutSeconds: 10
            failureThreshold: 6
          securityContext:
            allowPrivilegeEscalation: false
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: learner-checkpoints
              mountPath: /data/checkpoints
            - name: tensorboard-logs
              mountPath: /data/tensorboard
            - name: ca
              mountPath: /certs
              readOnly: true
      volumes:
        - name: learner-checkpoints
          persistentVolumeClaim:
            claimName: learner-checkpoints
        - name: tensorboard-logs
          persistentVolumeClaim:
            claimName: tensorboard-logs
        - name: ca
          secret:
            secretName: fusionrl-tls
            items:
              - {key: ca.pem, path: ca.pem}
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: learner-checkpoints
  labels:
    app.kubernetes.io/part-of: fusionrl
spec:
  accessModes: ["ReadWriteOnce"]
  resources:
    requests:
      storage: 10Gi
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: tensorboard-logs
  labels:
    app.kubernetes.io/part-of: fusionrl
spec:
  accessModes: ["ReadWriteOnce"]
  resources:
    requests:
      storage: 5Gi
