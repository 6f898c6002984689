"""The math of formation_control (numpy/scipy only; never imports rclpy).

Modules: :mod:`.model` (unicycle (2)), :mod:`.graph` (incidence, (5)),
:mod:`.exosystem` ((3), (21), A0-A2), :mod:`.parametrization` ((22)),
:mod:`.controller` ((15)-(17), (23)), :mod:`.scenario` (YAML schema),
:mod:`.simulation` (reference simulation), :mod:`.outputs` (CSV, metrics, Figure 2).
"""
