"""The model structures identification chooses among (twin.fitting.identify), the rack map's knots,
and the coarse starts of the terms the linear start cannot see."""

from __future__ import annotations

#: The parameters each model structure fits.
STRUCTURES: dict[str, tuple[str, ...]] = {
    "coulomb": ("motor_gain", "motor_damping", "cart_friction"),
    "deadband": ("motor_gain", "motor_damping", "cart_friction", "drive_deadband"),
    "stribeck": (
        "motor_gain",
        "motor_damping",
        "cart_friction",
        "stribeck_friction",
        "stribeck_velocity",
    ),
    "hinge": ("motor_gain", "motor_damping", "cart_friction", "rod_damping"),
    "direction": ("motor_gain", "motor_damping", "cart_friction", "reverse_gain_ratio"),
}
#: The ``rack`` structure: the rack's dry friction as a map along the rail (its knots evenly
#: from -x_limit to +x_limit, linear between) in place of one level. RACK_KNOTS of them (8.1
#: cm apart on the paper's rack), or as many as the base parameters' map has (--set
#: rack_friction_map=0,0,0,0,0 fits 5). Its written form is cart_friction = the knots' mean,
#: rack_friction_map = each knot less it.
RACK_KNOTS = 13
MAP = "rack_friction_map"
STRUCTURES["rack"] = ("motor_gain", "motor_damping", MAP)
#: The structures fitted when none are named: all but ``rack``, whose map costs a replay of
#: every log a knot in each step of the fit, and needs logs that travel the rail (``ramp``).
DEFAULT_STRUCTURES = tuple(s for s in STRUCTURES if s != "rack")
#: The map's regularisation (counts per N): each difference of neighbouring knots is a residual
#: row of this weight, so the map stays flat where the logs say little (beyond the range the
#: cart travelled) and smooth where they say much.
MAP_SMOOTHING = 3.0
#: The rod's parameters, fitted on top of any structure with ``rod=True`` (``--rod``).
ROD = ("rod_mass", "rod_length")
#: Coarse starts for the terms the linear start cannot see; the twin's residual at each picks
#: the start (a dead band is started with the same total friction, F_c + C1 band).
STARTS: dict[str, tuple[float, ...]] = {
    "drive_deadband": (0.0, 0.25, 0.5, 1.0, 1.5, 2.0),  # V
    "stribeck_friction": (0.0, 0.25, 0.5, 1.0, 2.0),  # N
    "stribeck_velocity": (0.003, 0.01, 0.03),  # m/s
    "rod_damping": (0.0, 0.001, 0.003, 0.01),  # N m s/rad
    "reverse_gain_ratio": (1.0, 0.7, 0.85, 1.2),
}
