# The secured router (`fusion deploy router`, deploy/entrypoint.sh): started as root only to hand
# its key to the unprivileged user, as in docker-compose.yml. Every role reaches it as
# tls/router:7447 through the Service, a name its certificate carries.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: router
  labels:
    app.kubernetes.io/part-of: fusionrl
    app.kubernetes.io/component: router
spec:
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/part-of: fusionrl
      app.kubernetes.io/component: router
  template:
    metadata:
      labels:
        app.kubernetes.io/part-of: fusionrl
        app.kubernetes.io/component: router
    spec:
      # compose's `init: true`: the pod's pause process is PID 1 and reaps
      shareProcessNamespace: true
      enableServiceLinks: false
      automountServiceAccountToken: false
      terminationGracePeriodSeconds: 30
      containers:
        - name: router
          image: fusionrl:cpu
          imagePullPolicy: IfNotPresent
          args: ["router", "--listen", "tls/0.0.0.0:7447"]
          env:
            - name: FUSIONRL_ACTOR_PASSWORD
              valueFrom:
                secretKeyRef: {name: fusionrl-passwords, key: FUSIONRL_ACTOR_PASSWORD}
            - name: FUSIONRL_LEARNER_PASSWORD
              valueFrom:
                secretKeyRef: {name: fusionrl-passwords, key: FUSIONRL_LEARNER_PASSWORD}
            - name: FUSIONRL_REPLAY_PASSWORD
              valueFrom:
                secretKeyRef: {name: fusionrl-passwords, key: FUSIONRL_REPLAY_PASSWORD}
            - name: FUSIONRL_MONITOR_PASSWORD
              valueFrom:
                secretKeyRef: {name: fusionrl-passwords, key: FUSIONRL_MONITOR_PASSWORD}
            - name: FUSIONRL_SUPERVISOR_PASSWORD
              valueFrom:
                secretKeyRef: {name: fusionrl-passwords, key: FUSIONRL_SUPERVISOR_PASSWORD}
            - name: FUSIONRL_OPERATOR_PASSWORD
              valueFrom:
                secretKeyRef: {name: fusionrl-passwords, key: FUSIONRL_OPERATOR_PASSWORD}
          ports:
            - name: zenoh-tls
              containerPort: 7447
              protocol: TCP
          readinessProbe:
            tcpSocket:
              port: 7447
            initialDelaySeconds: 5
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 12
          securityContext:
            runAsUser: 0
            runAsGroup: 0
            allowPrivilegeEscalation: false
            capabilities:
              drop: ["ALL"]
              # copy the key into the tmpfs, hand it to uid 10001 (chown, chmod), drop to it
              add: ["CHOWN", "FOWNER", "SETUID", "SETGID"]
            seccompProfile:
              type: RuntimeDefault
          volumeMounts:
            - name: tls
              mountPath: /certs
              readOnly: true
            - name: private
              mountPath: /run/fusion
      volumes:
        - name: tls
          secret:
            secretName: fusionrl-tls
            defaultMode: 0400
            items:
              - {key: ca.pem, path: ca.pem}
              - {key: router.pem, path: router.pem}
              - {key: router-key.pem, path: router-key.pem}
        - name: private
          emptyDir:
            medium: Memory
            sizeLimit: 16Mi
---
apiVersion: v1
kind: Service
metadata:
  name: router
  labels:
    app.kubernetes.io/part-of: fusionrl
    app.kubernetes.io/component: router
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/part-of: fusionrl
    app.kubernetes.io/component: router
  ports:
    - name: zenoh-tls
      port: 7447
      targetPort: zenoh-tls
      protocol: TCP
