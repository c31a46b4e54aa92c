# The settings every role shares: x-zenoh-env of docker-compose.yml, with compose's defaults
# (FUSION_PRESET=local, FUSION_RUN=default). Any other setting goes in as FUSION_<SECTION>__<FIELD>
# here or in a role's env (docs/cluster.md, "Change settings").
apiVersion: v1
kind: ConfigMap
metadata:
  name: fusionrl-settings
  labels:
    app.kubernetes.io/part-of: fusionrl
data:
  FUSION_PRESET: local
  FUSION_ZENOH__RUN: default
  FUSION_ZENOH__CONNECT: tls/router:7447
  FUSION_ZENOH__MODE: client
  FUSION_ZENOH__TLS_ROOT_CA: /certs/ca.pem
  FUSION_ZENOH__OPEN_TIMEOUT_S: "30"
