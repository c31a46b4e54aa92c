"""fusionrl: sensor-fusion deep reinforcement learning for robot control (Bohez et al., IROS
2017), distributed over Eclipse Zenoh.

The sub-packages are the layers, lowest first; a module imports only from its own layer and
those below it (``tests/unit/test_layers.py`` holds the rule, docs/architecture.md explains it):

- :mod:`fusionrl.core`: what every part shares: configuration, wire schema, key expressions,
  the zenoh session, stats, the task's fixed numbers;
- :mod:`fusionrl.arena`: the simulator (two backends, the Gymnasium env) and the scripted
  controller; :mod:`fusionrl.models`: the Q-networks of Table I, DropPath, weights files;
- :mod:`fusionrl.evaluation`: start configurations, policies, roll-outs and scores;
- the roles :mod:`fusionrl.replay`, :mod:`fusionrl.actors`, :mod:`fusionrl.learner`,
  :mod:`fusionrl.robot`, each one process of the system;
- :mod:`fusionrl.app`: the ``fusion`` command, the local supervisor, experiments and deployment.
"""
