"""pilotsim: forcing functions, closed-loop simulation and identification of pilot models.

Vocabulary used everywhere (code, files, CLI, docs):
signals ``t, ft, fd, e, x, u`` (time, target, disturbance, error, controlled-element output,
pilot control output) and parameters ``K_pv, T_L, T_I, K_pm, tau_v, tau_m, omega_nm, zeta_nm``.
"""

from pilotsim.errors import PilotsimError

__version__ = "0.1.0"
__all__ = ["PilotsimError", "__version__"]
