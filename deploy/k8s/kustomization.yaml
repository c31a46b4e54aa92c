# fusionrl on Kubernetes: the roles of docker-compose.yml as a kustomize base (docs/cluster.md,
# "Many machines"). Validated only (tests/unit/test_k8s.py), never applied to a cluster.
#
#   kubectl create secret generic fusionrl-passwords --from-env-file=.env   # fusion deploy secrets
#   kubectl create secret generic fusionrl-tls --from-file=deploy/certs/ca.pem \
#     --from-file=deploy/certs/router.pem --from-file=deploy/certs/router-key.pem
#   kubectl apply -k deploy/k8s
#   kubectl scale deployment/actor --replicas=40
#
# No credential is part of the base: both Secrets are created by hand from the files that
# `fusion deploy secrets` and `fusion certs` write, and every pod that needs one refuses to
# start until it exists. Change the image, the settings or the sizes in an overlay of your own
# (`images:`, a patch of settings.yaml); the base has no generators, so tests/unit/test_k8s.py
# can read it without kustomize too.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - settings.yaml
  - router.yaml
  - replay.yaml
  - learner.yaml
  - actor.yaml
