"""The two comparison controllers of the paper's Results, re-implemented with a reconstructed structure.

Their original texts were not available: each module follows the structural
reconstruction of ``docs/paper-map.md`` (§8 and §9), with every
constant a parameter and a switch wherever a parameter's role is a guess.
Label them "re-implemented, structure reconstructed" wherever they are shown.

Both follow the paper's law's interface (``controller.core``): a frozen
parameter dataclass, a separate state value, ``initial_state(params, obs)``
and ``step(params, state, obs) -> (state, output)`` on a
``controller.core.Observation``. numpy and the standard library only.
"""
