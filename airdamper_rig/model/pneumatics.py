"""Pneumatic flow laws of the plant (pure scalar maths, SI units; called in the ODE right-hand side).

- ISO 6358 valve flow: sonic conductance C [m^3/(s Pa)] (1 dm^3/(s bar) = 1e-8 m^3/(s Pa)), critical
  pressure ratio b, upstream density at ANR reference (293.15 K, 100 kPa, 1.185 kg/m^3). Above a pressure
  ratio of 0.999 the flow falls linearly to zero (the laminar end of ISO 6358-3), which keeps the law
  Lipschitz at equilibrium.
- Capillary (Hagen-Poiseuille, isothermal compressible): m = c_r (p_a^2 - p_b^2) / (2 R T).
- Thermal relaxation of a gas volume towards its wall temperature with time constant tau.

One model, two executions: these are plain Python (a few float operations each), so a hardware node (the
pressure controller's safety observer) calls them without a JIT compiler; ``model/plant_kernel.py`` compiles
these same functions with numba for the plant's right-hand side, and a test checks that both agree.
"""

from __future__ import annotations

import math

from airdamper_rig.model.geometry import GAS_CONSTANT_AIR_J_PER_KG_K

ANR_TEMPERATURE_K = 293.15
ANR_DENSITY_KG_PER_M3 = 1.185
LAMINAR_PRESSURE_RATIO = 0.999
DM3_PER_S_BAR_IN_SI = 1.0e-8
"""1 dm^3/(s bar) in m^3/(s Pa)."""
# the rig's proportional fill/vent valve, nominal (the plant's defaults and the controller's valve model)
VALVE_SUPPLY_PRESSURE_PA = 7.0e5
VALVE_CONDUCTANCE_M3_PER_S_PA = 0.1 * DM3_PER_S_BAR_IN_SI  # fill and vent path each
VALVE_CRITICAL_PRESSURE_RATIO = 0.3


def iso6358_flow_function(pressure_ratio: float, critical_ratio: float) -> float:
    """Flow fraction phi(p_down/p_up) in [0, 1]: 1 when choked (ratio <= b), elliptic above, 0 at ratio 1."""
    if pressure_ratio <= critical_ratio:
        return 1.0
    if pressure_ratio >= 1.0:
        return 0.0
    if pressure_ratio > LAMINAR_PRESSURE_RATIO:
        edge = (LAMINAR_PRESSURE_RATIO - critical_ratio) / (1.0 - critical_ratio)
        phi_edge = math.sqrt(1.0 - edge * edge)
        return phi_edge * (1.0 - pressure_ratio) / (1.0 - LAMINAR_PRESSURE_RATIO)
    r = (pressure_ratio - critical_ratio) / (1.0 - critical_ratio)
    return math.sqrt(1.0 - r * r)


def iso6358_mass_flow_kg_s(
    p_from_pa: float,
    p_to_pa: float,
    t_from_k: float,
    t_to_k: float,
    conductance_m3_per_s_pa: float,
    critical_ratio: float,
) -> float:
    """Signed mass flow [kg/s] from the ``from`` side to the ``to`` side of a valve (negative = reverse)."""
    if conductance_m3_per_s_pa <= 0.0 or p_from_pa == p_to_pa:
        return 0.0
    if p_from_pa > p_to_pa:
        up, down, t_up, sign = p_from_pa, p_to_pa, t_from_k, 1.0
    else:
        up, down, t_up, sign = p_to_pa, p_from_pa, t_to_k, -1.0
    phi = iso6358_flow_function(down / up, critical_ratio)
    return (
        sign
        * conductance_m3_per_s_pa
        * ANR_DENSITY_KG_PER_M3
        * up
        * math.sqrt(ANR_TEMPERATURE_K / t_up)
        * phi
    )


def capillary_mass_flow_kg_s(
    p_from_pa: float, p_to_pa: float, conductance_m3_per_pa_s: float, temperature_k: float
) -> float:
    """Laminar isothermal capillary mass flow [kg/s]: c_r (p_from^2 - p_to^2) / (2 R T)."""
    return (
        conductance_m3_per_pa_s
        * (p_from_pa * p_from_pa - p_to_pa * p_to_pa)
        / (2.0 * GAS_CONSTANT_AIR_J_PER_KG_K * temperature_k)
    )
