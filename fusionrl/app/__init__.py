"""The application layer: the ``fusion`` command's root, ``fusion train``'s supervisor, the
experiments (eval, refine, report, summary), deploy and security tooling, and the monitor.

It may import every layer below it (:mod:`fusionrl.core` and up to the roles); nothing imports it
(``tests/unit/test_layers.py`` holds the rule).
"""
