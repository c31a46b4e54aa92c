# The replay: one replica whose snapshots live on its own volume (a volumeClaimTemplate), so that
# a restarted or rescheduled replay reloads what it held.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: replay
  labels:
    app.kubernetes.io/part-of: fusionrl
    app.kubernetes.io/component: replay
spec:
  serviceName: replay
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/part-of: fusionrl
      app.kubernetes.io/component: replay
  template:
    metadata:
      labels:
        app.kubernetes.io/part-of: fusionrl
        app.kubernetes.io/component: replay
    spec:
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
        - name: replay
          image: fusionrl:cpu
          imagePullPolicy: IfNotPresent
          args: ["replay"]
          envFrom:
            - configMapRef:
                name: fusionrl-settings
          env:
            - name: FUSION_ZENOH__USER
              value: replay
            - name: FUSION_ZENOH__PASSWORD
              valueFrom:
                secretKeyRef: {name: fusionrl-passwords, key: FUSIONRL_REPLAY_PASSWORD}
            - name: FUSION_REPLAY__SNAPSHOT_DIR
              value: /data/replay
          readinessProbe:
            exec:
              command: ["fusion-entrypoint", "healthcheck", "replay"]
            initialDelaySeconds: 30
            periodSeconds: 10
            timeoutSeconds: 10
            failureThreshold: 6
          securityContext:
            allowPrivilegeEscalation: false
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: replay-snapshots
              mountPath: /data/replay
            - name: ca
              mountPath: /certs
              readOnly: true
      volumes:
        - name: ca
          secret:
            secretName: fusionrl-tls
            items:
              - {key: ca.pem, path: ca.pem}
  volumeClaimTemplates:
    - metadata:
        name: replay-snapshots
        labels:
          app.kubernetes.io/part-of: fusionrl
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 10Gi
---
# The StatefulSet's governing Service (headless); the replay listens on nothing, roles reach it
# through the router.
apiVersion: v1
kind: Service
metadata:
  name: replay
  labels:
    app.kubernetes.io/part-of: fusionrl
    app.kubernetes.io/component: replay
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/part-of: fusionrl
    app.kubernetes.io/component: replay
