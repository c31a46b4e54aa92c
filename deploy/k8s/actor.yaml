# The actors: `kubectl scale deployment/actor --replicas=N`. Each takes its pod's name as its id
# (the downward API's metadata.name, e.g. actor-5d8f7c9b4-x2k9q), and deploy/entrypoint.sh
# derives its seed from its hostname, which is that same name.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: actor
  labels:
    app.kubernetes.io/part-of: fusionrl
    app.kubernetes.io/component: actor
spec:
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/part-of: fusionrl
      app.kubernetes.io/component: actor
  template:
    metadata:
      labels:
        app.kubernetes.io/part-of: fusionrl
        app.kubernetes.io/component: actor
    spec:
      shareProcessNamespace: true
      enableServiceLinks: false
      automountServiceAccountToken: false
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      # spread over the nodes where it can
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/part-of: fusionrl
              app.kubernetes.io/component: actor
      containers:
        - name: actor
          image: fusionrl:cpu
          imagePullPolicy: IfNotPresent
          args: ["actor", "--id", "$(POD_NAME)"]
          envFrom:
            - configMapRef:
                name: fusionrl-settings
          env:
            - name: POD_NAME
              valueFrom:
                fieldRef:
                  fieldPath: metadata.name
            - name: FUSION_ZENOH__USER
              value: actor
            - name: FUSION_ZENOH__PASSWORD
              valueFrom:
                secretKeyRef: {name: fusionrl-passwords, key: FUSIONRL_ACTOR_PASSWORD}
          readinessProbe:
            exec:
              command: ["sh", "-c", "fusion-entrypoint healthcheck actor \"$POD_NAME\""]
            initialDelaySeconds: 60
            periodSeconds: 30
            timeoutSeconds: 10
            failureThreshold: 3
          securityContext:
            allowPrivilegeEscalation: false
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: ca
              mountPath: /certs
              readOnly: true
      volumes:
        - name: ca
          secret:
            secretName: fusionrl-tls
            items:
              - {key: ca.pem, path: ca.pem}
