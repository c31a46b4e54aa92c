# Copy to docker-compose.override.yml (next to docker-compose.yml; compose reads it by itself)
# to change role settings. Every setting is FUSION_<SECTION>__<FIELD> (fusionrl/core/config/*.py);
# what is not set here keeps the default of fusionrl/core/config.
services:
  replay:
    environment:
      FUSION_REPLAY__CAPACITY: "1000000"        # paper Sec. V: a 1M-transition pool
      FUSION_REPLAY__MIN_SIZE_TO_SAMPLE: "10000"
  learner:
    environment:
      FUSION_LEARNER__ARCHITECTURE: late-acc
      FUSION_LEARNER__TOTAL_UPDATES: "1500000"  # paper Sec. V: 1.5M minibatches
  actor:
    environment:
      FUSION_ACTOR__NUM_ENVS: "16"
      FUSION_ARENA__SENSOR_OFFLINE_EPISODE_P: "0.0"
