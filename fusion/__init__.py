"""What every role shares: configuration, wire schema, key expressions, zenoh sessions, CLI root.

Public names: :mod:`fusion.config` (``Settings``, ``load_settings``), :mod:`fusion.keys`
(``Keys``), :mod:`fusion.wire` (``Transitions``, ``encode``, ``decode``), :mod:`fusion.session`
(``open_session``), :mod:`fusion.stats` (``Announcer``).
"""
