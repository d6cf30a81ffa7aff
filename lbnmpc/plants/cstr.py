"""An exothermic CSTR with a heat input: badly scaled units and a small uncertain rate.

The classic first-order exothermic reactor (Seborg et al.), in SI-like units with time in
seconds: concentration ``C_A`` [mol/L] around 0.5, temperature ``T`` [K] around 350, and
the heat input ``Q_h`` [W] around −41 700 (cooling) — four orders of magnitude between
the coordinates, the case the issue's user tried. The rate ``k(T) = k_ref exp(−E/R (1/T
− 1/T_ref))`` has the uncertain pre-exponential ``k_ref`` ≈ 0.0167 1/s, entering affinely:

    dC_A/dt = q/V (C_Af − C_A) − k C_A
    dT/dt   = q/V (T_f − T) + (−ΔH)/(ρ c_p) k C_A + Q_h / (ρ c_p V)

With no jacket term the operating point is open-loop unstable (thermal runaway, pole
≈ +0.1 1/s). The equilibrium is found by :func:`lbnmpc.trim` from the setpoint
``C_A = 0.5`` (temperature and heat input solved), so it is exact to machine precision.

Operating window (the defaults), and why
----------------------------------------
A CSTR is run within a few kelvin of its setpoint: the sets are the operating window,
not the physical envelope, and the sound tube bounds the linearization remainder over
them (:mod:`lbnmpc.tubes.remainder`). The Arrhenius factor changes by
``exp(E/R · ΔT / T²)``: ×2.0 over ±10 K, ×1.24 over ±3 K; the heat-generation Jacobian
``∂Ṫ/∂C_A ∝ k(T)`` and ``∂Ṫ/∂T ∝ k(T) C_A`` change with it, and the remainder per
step, ``(J(x̄) − J(x_e)) e``, grows with the window times the gap e it feeds back into.

* ``T_e ± 3 K``: the temperature window; at ±3 K the remainder takes 6.6 % of the
  one-step bound ``W ⊕ R`` and the fixed point settles in 4 iterations. At ±5 K
  (N = 20) the default tube gain (the gentlest r of :mod:`lbnmpc.scaling`, ρ(A_K) =
  0.983) diverges while a stiffer one (r = 1) designs; at ±10 K every gain fails.
* ``C_A = 0.5 ± 0.1 mol/L``: ±20 % product quality. The bilinear term ``k(T) C_A``
  makes the C_A range part of the Jacobian's spread too (±0.2 gives a smaller Ω).
* ``Q_h = Q_e ± 20 kW``: ±0.84 K/s of heating/cooling authority against a runaway
  of 0.1 1/s × 3 K = 0.3 K/s at the edge of the window.
* ``Ts = 1 s``: a tenth of the fastest time constant (the runaway, 10 s; the
  concentration's is 30 s, the residence time 60 s), so Euler is accurate
  (``Ts |λ| ≈ 0.1``) and the per-step remainder small.
* Design (``examples/cstr.toml``): ``N = 20`` covers two runaway time constants and
  two thirds of the concentration's; ``Q = diag(100, 10)`` (0.1 mol/L of C_A costs as
  much as 0.32 K of T: temperature is the safety variable), ``R = 1/20000²`` (Bryson).
  With Bryson's ``Q = diag(1/0.1², 1/3²)`` the design exists too, but the default
  ``τ = 0.01 λ_min(Q) = 1.1e-3`` leaves the decrease condition so little slack against
  the bilinear term that α = 0.0013 (Ω reaches 0.044 K in T) and a start 2 K off the
  setpoint cannot reach Ω in 20 steps; with ``Q_T = 10`` (τ = 0.1) the constraints bind
  instead, α = 1.51 and Ω reaches 0.36 K.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..plant import Plant
from ..sets import Box


def cstr(Ts: float = 1.0, theta_nominal: float = 1 / 60, *,
         theta_true: float | None = 0.0172, theta_box: tuple[float, float] = (0.016, 0.0175),
         setpoint: float = 0.5, concentration_band: float = 0.1,
         temperature_band: float = 3.0, heat_band: float = 20000.0) -> Plant:
    """The CSTR, Euler-discretized with ``Ts``; θ = (k_ref,) [1/s].

    Parameters
    ----------
    Ts : float
        Sampling period [s]: the residence time is 60 s and the runaway pole ~0.1 1/s,
        so 1 s is fast for the process and Euler is accurate (Ts·|λ| ≈ 0.1).
    theta_nominal, theta_true : float
        Nominal and true k_ref at T_ref = 350 K [1/s] (the nominal is Seborg's
        7.2e10/min · exp(−8750/350) ≈ 1/60 per second).
    theta_box : (float, float)
        Where k_ref may lie: −4 % to +5 %, a rate constant fitted on plant data (a wider
        box makes W, per step, a sizeable part of the 3 K window of an unstable process):
        W is then about ±0.13 K and ±6e-4 mol/L per step.
    setpoint : float
        C_A at the equilibrium [mol/L]; T and Q_h follow by trim.
    concentration_band, temperature_band : float
        X = ``setpoint ± concentration_band`` × ``T_e ± temperature_band`` (0.1 mol/L,
        3 K): product quality and the operating window a runaway must not leave (see the
        module docstring for why a few kelvin and not ten).
    heat_band : float
        U = ``Q_e ± heat_band`` [W]: the heater/cooler's authority around the operating
        heat flow.

    Returns
    -------
    Plant
    """
    q_over_V, CAf, Tf, E_R, Tref = 1 / 60, 1.0, 350.0, 8750.0, 350.0
    dH_rhoCp = 5e4 / 239.0          # (−ΔH)/(ρ c_p) [K·L/mol]
    rhoCpV = 1000.0 * 0.239 * 100.0  # ρ c_p V [J/K]

    def rhs(x, u, th):
        k = th[0] * ca.exp(-E_R * (1 / x[1] - 1 / Tref))
        return ca.vertcat(q_over_V * (CAf - x[0]) - k * x[0],
                          q_over_V * (Tf - x[1]) + dH_rhoCp * k * x[0] + u[0] / rhoCpV)

    common = dict(
        theta_nominal=np.array([theta_nominal], float),
        theta_true=None if theta_true is None else np.array([theta_true], float),
        theta_box=Box(np.array([theta_box[0]], float), np.array([theta_box[1]], float)),
        name="cstr", state_names=("C_A", "T"), input_names=("Q_h",), theta_names=("k_ref",),
        state_units=("mol/L", "K"), input_units=("W",), theta_units=("1/s",))
    # The equilibrium from the setpoint by trim (T and Q_h solved), over wide sets; the
    # plant returned has its sets centred on it.
    wide = Plant.from_continuous(
        rhs, nx=2, nu=1, Ts=Ts, ntheta=1,
        X=Box(np.array([0.0, 300.0]), np.array([1.0, 400.0])),
        U=Box(np.array([-1e5]), np.array([1e5])),
        trim={"x": {"C_A": setpoint}, "x_guess": [setpoint, Tref], "u_guess": [-4e4]},
        **common)
    xe, ue = wide.x_e, wide.u_e
    lo = np.array([setpoint - concentration_band, xe[1] - temperature_band])
    hi = np.array([setpoint + concentration_band, xe[1] + temperature_band])
    return wide.replace(X=Box(lo, hi), U=Box(ue - heat_band, ue + heat_band))
