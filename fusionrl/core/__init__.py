"""What every role shares: configuration, wire schema, key expressions, zenoh sessions, CLI root.

Public names: :mod:`fusionrl.core.config` (``Settings``, ``load_settings``),
:mod:`fusionrl.core.keys` (``Keys``), :mod:`fusionrl.core.wire` (``Transitions``, ``encode``,
``decode``), :mod:`fusionrl.core.session` (``open_session``), :mod:`fusionrl.core.stats`
(``Announcer``).
"""
