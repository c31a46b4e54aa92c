"""The actor role: K simulated arenas stepped in lockstep, exploration, sensor faults, and the
experience they send to the replay (:func:`fusionrl.actors.actor.run_actor`); the evaluator
process that scores the learner's weights on fixed starts lives here too."""
