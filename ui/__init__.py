"""Browser dashboard (viser scene and panels).

Reserved for the dashboard issue; the headless core lives in ``controller``
(the law) and ``server`` (plant, presets, simulation, CLI).
"""
